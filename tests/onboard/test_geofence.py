"""Geofence reactions in flight (paper 7.3.1): breaches confirmed after 5 samples at 10 Hz, soft -> return
home, hard -> termination, the ceiling included; each within its window of the estimate leaving the box."""

from __future__ import annotations

import math

import numpy as np
import pytest

from choreography.compile import compile_show
from choreography.source import parse_show
from onboard.faults import parse_fault
from onboard.geofence import CONFIRM_SAMPLES, RATE_HZ, outside
from onboard.params import ControlParams
from onboard.vehicle import MODES, Fleet, FleetConfig
from tests.conftest import show_text

TIGHT = """
[[formation]]
name = "line"
at = 14.0
hold = 30.0
shape = { kind = "line", length = 6.0, center = [0, 0, 15] }
lights = { color = "#ffffff" }
"""


@pytest.fixture(scope="module")
def tight_show(tmp_path_factory):
    text = show_text(TIGHT).replace("performance = [80, 80, 60]", "performance = [30, 60, 16]")
    text = text.replace("soft = [100, 100, 70]", "soft = [34, 64, 18]").replace("hard = [150, 150, 80]",
                                                                                  "hard = [40, 70, 21]")
    path = tmp_path_factory.mktemp("fence") / "tight.toml"
    path.write_text(text)
    # Fences far tighter than the compiler accepts for the wind (a breach would drift through them): forced.
    return compile_show(parse_show(path), force=True)


def _fly(show, faults, until_s):
    t1 = 1000.0
    # The tracking-error landing is set aside here so that the fence alone decides.
    cfg = FleetConfig(seed=2, faults=tuple(parse_fault(s) for s in faults),
                      control=ControlParams(tracking_error_limit_m=100.0))
    f = Fleet(show, [1, 2, 3, 4], cfg, t1, t1 + show.segments.takeoff_end_s)
    trace = []
    while f.show_time_of(f.t) < until_s:
        t = f.show_time_of(f.t)                  # the step's time: its checks and events carry it
        f.step()
        trace.append((t, f.kf_x[:, 0:3].copy()))
    return f, trace


def _first_outside(trace, k, box):
    return next(t for t, p in trace if outside(p[k:k + 1], box)[0])


def test_breaches_take_their_precautions_within_the_confirmation_window(tight_show):
    gf = tight_show.geofence
    f, trace = _fly(tight_show, ["1:gust=[32,0,0]@20", "2:gust=[0,0,30]@20"], 30.0)
    # The paper's 5 samples at 10 Hz: the 10 Hz check that first sees the estimate outside comes 0 to 4
    # control steps (0.08 s) after it left, and confirms 4 checks later.
    assert (CONFIRM_SAMPLES, RATE_HZ) == (5, 10.0)
    window = 0.4 - 1e-6, 0.48 + 1e-6
    # Drone 1, blown sideways: soft fence -> return home, then the hard fence -> terminated.
    ev = {e["mode"]: e for e in f.events[0] if e["mode"] in ("return_home", "terminated")}
    assert ev["return_home"]["cause"] == "soft geofence breached"
    assert window[0] <= ev["return_home"]["t"] - _first_outside(trace, 0, gf.soft_m) <= window[1]
    assert ev["terminated"]["cause"] == "hard geofence breached"
    assert window[0] <= ev["terminated"]["t"] - _first_outside(trace, 0, gf.hard_m) <= window[1]
    assert MODES[f.mode[0]] == "terminated"
    # Drone 2, lifted through the ceiling: the height counts as much as the sides.
    up = {e["mode"]: e for e in f.events[1] if e["mode"] in ("return_home", "terminated")}
    assert up["return_home"]["cause"] == "soft geofence breached"
    assert window[0] <= up["return_home"]["t"] - _first_outside(trace, 1, gf.soft_m) <= window[1]
    assert up["terminated"]["cause"] == "hard geofence breached"
    assert window[0] <= up["terminated"]["t"] - _first_outside(trace, 1, gf.hard_m) <= window[1]
    # Drones 3 and 4 stayed inside and flew on.
    for k in (2, 3):
        assert not any(e["cause"].endswith("geofence breached") for e in f.events[k])
        assert MODES[f.mode[k]] == "path"


def test_a_short_excursion_is_not_a_breach(tight_show):
    # Four samples outside then back: not confirmed (a brief estimate glitch is not a breach).
    from onboard.geofence import update_counts

    counts = np.zeros(1, dtype=int)
    for out in [True] * 4 + [False] + [True] * 4:
        counts, confirmed = update_counts(counts, np.array([out]))
        assert not confirmed.any()
    counts, confirmed = update_counts(counts, np.array([True]))
    assert confirmed.all()
    assert math.isclose(RATE_HZ, 10.0)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_outside_each_side_and_the_ceiling_exactly(axis):
    box = (30.0, 60.0, 16.0)
    edge = [15.0, 30.0, 16.0][axis]
    p = np.zeros((4, 3))
    p[:, 2] = 5.0
    p[0, axis] = edge                       # on the fence: inside
    p[1, axis] = np.nextafter(edge, np.inf)  # the smallest step beyond: outside
    p[2, axis] = edge - 1.0                 # a metre inside
    p[3, axis] = -edge if axis < 2 else 5.0     # the other side's fence (the ground for z: inside)
    assert outside(p, box).tolist() == [False, True, False, False]
    p[3, axis] = -np.nextafter(edge, np.inf) if axis < 2 else -1.0
    assert outside(p[3:], box).tolist() == [axis < 2]        # below the ground is not a geofence breach


def test_the_fence_holds_on_the_backup_gps_and_waits_for_a_fix_without_any(tight_show):
    # Drone 3 has lost RTK (home on the backup GPS) when a gust blows it out: the backup's fix still
    # places it, so the fence counts (a cause of another root within 5 s: terminated). Drone 4 has lost
    # every GPS (descending on the spot) when it is blown out: its IMU-only estimate leaves the box too,
    # but without a fix the fence does not act on it (7.3.1 needs a position; the descent goes on).
    gf = tight_show.geofence
    f, trace = _fly(tight_show, ["3:rtk_loss@19", "3:gust=[32,0,0]@20", "4:gps_loss@19", "4:gust=[32,0,0]@22"],
                    26.0)
    three = [e for e in f.events[2] if "geofence" in e["cause"]]
    assert three and MODES[f.mode[2]] == "terminated", f.events[2]
    assert any(e["cause"] == "RTK lost: backup GPS took over" for e in f.events[2])
    assert _first_outside(trace, 3, gf.hard_m) > 22.0                 # the estimate left the box
    assert not any("geofence" in e["cause"] for e in f.events[3]), f.events[3]
    assert MODES[f.mode[3]] == "safety_descending", f.events[3]
