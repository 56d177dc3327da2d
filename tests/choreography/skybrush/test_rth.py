"""The `.skyb` return-home plan read off the compiled contingency plan: times, targets, timing, round trip, inspect."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from choreography.cli import main
from choreography.skybrush import skyb
from choreography.skybrush.convert import export_skyb
from choreography.skybrush.rth import OVER_THE_PAD, TO_LAYER, rth_entries, window_entries

SCALE = 1


def _leg(shape, name):
    return next((leg for leg in shape.legs if leg.name == name), None)


def test_one_entry_per_return_window_at_its_end(singapore16):
    plan = singapore16.contingency
    ends = sorted({math.ceil(w.abort_to_s - 1e-6) for w in plan.return_windows})
    for i in range(singapore16.n_drones):
        got = window_entries(singapore16, i, SCALE)
        assert [we.entry.time_s for we in got] == ends
        for we in got:
            win = plan.return_windows[we.window]
            assert we.entry.time_s == math.ceil(win.abort_to_s - 1e-6)
            assert we.departure == plan.departures[int(win.picks[i])]
            # Of windows ending within one second, the entry is the last one's.
            later = plan.return_windows[we.window + 1:]
            assert not later or math.ceil(later[0].abort_to_s - 1e-6) > we.entry.time_s
        # The library's rule (first entry at or after the trigger) gives each window's own entry at its end.
        rp = skyb.RthPlan(SCALE, 3000.0, singapore16.home[i][None] * 1000, tuple(we.entry for we in got))
        by_time = {we.entry.time_s: we.window for we in got}
        for w, win in enumerate(plan.return_windows):
            e = rp.evaluate_at(win.abort_to_s)
            assert by_time[e.time_s] >= w and e.time_s - win.abort_to_s < 1.0


def test_targets_end_over_the_pad_at_the_plans_layer(singapore16):
    plan = singapore16.contingency
    for i in range(singapore16.n_drones):
        pad = singapore16.home[i]
        points, entries = rth_entries(singapore16, i, SCALE)
        assert np.array_equal(points, pad[None])
        for we, e in zip(window_entries(singapore16, i, SCALE), entries):
            shape = plan.shapes[we.departure.shape]
            start_of_descent = shape.waypoints[i, shape.land_leg]
            assert np.allclose(start_of_descent[:2], pad[:2], atol=1e-6)
            assert we.layer_m == pytest.approx(start_of_descent[2])
            assert e.action == skyb.RTH_GO_TO and e.target == 0
            assert abs(e.arrival_altitude_mm - we.layer_m * 1000) <= SCALE / 2
            # Flown as the library flies it from the show position at the window's end: hold, neck, go to.
            p = singapore16.trajectories[i].evaluate(singapore16.contingency.return_windows[we.window].abort_to_s)
            after_neck = p[2] * 1000 + e.pre_neck_mm
            assert abs(after_neck - we.layer_m * 1000) <= SCALE / 2 + 1e-6


def test_timing_follows_the_picks_route_within_a_second_and_the_speed_limits(singapore16):
    plan, lim = singapore16.contingency, singapore16.limits
    delayed = 0
    for i in range(singapore16.n_drones):
        for we in window_entries(singapore16, i, SCALE):
            e, dep = we.entry, we.departure
            shape = plan.shapes[dep.shape]
            up, over = _leg(shape, TO_LAYER), _leg(shape, OVER_THE_PAD)
            if up is None or over is None:
                continue
            climb_at = dep.depart_s + up.t0_s
            leave_at = e.time_s + e.pre_delay_s
            if climb_at >= e.time_s - 0.5:
                assert abs(leave_at - climb_at) <= 0.5
            else:
                assert e.pre_delay_s == 0
            delayed += e.pre_delay_s > 0
            neck_v = lim.max_speed_up_mps if e.pre_neck_mm > 0 else lim.max_speed_down_mps
            assert abs(e.pre_neck_mm) / 1000 <= neck_v * e.pre_neck_s + 1e-9
            over_at = leave_at + e.pre_neck_s
            assert over_at >= dep.depart_s + over.t0_s - 1.0
            if abs(e.pre_neck_mm) / 1000 < neck_v * (e.pre_neck_s - 1):
                assert abs(over_at - (dep.depart_s + over.t0_s)) <= 1.0
            p = singapore16.trajectories[i].evaluate(plan.return_windows[we.window].abort_to_s)
            dist = float(np.hypot(*(singapore16.home[i][:2] - p[:2])))
            assert dist <= lim.max_speed_xy_mps * e.duration_s + 1e-9 and e.duration_s >= 1
            assert over_at + e.duration_s >= dep.depart_s + over.t0_s + over.duration_s - 1.0
    assert delayed > 0


def test_export_round_trip_is_exact_and_inspect_prints_every_entry(singapore16, tmp_path, capsys):
    files, _ = export_skyb(singapore16)
    scale = skyb.decode_skyb(files[0]).trajectory.scale
    for i, data in enumerate(files):
        back = skyb.decode_skyb(data, f"drone {i + 1}").rth_plan
        points, entries = rth_entries(singapore16, i, scale)
        assert back.entries == tuple(entries)
        assert np.abs(back.points_mm - points * 1000).max() <= scale / 2
        assert back.max_accel_mmps2 == pytest.approx(singapore16.limits.max_accel_mps2 * 1000)
    path = tmp_path / "drone_03.skyb"
    path.write_bytes(files[2])
    assert main(["inspect", str(path), "--all"]) == 0
    text = capsys.readouterr().out
    entries = rth_entries(singapore16, 2, scale)[1]
    assert f"rth plan    1 points, {len(entries)} entries" in text
    for e in entries:
        line = (f"up to t={e.time_s} s: go to target at arrival altitude point 0 in {e.duration_s} s at "
                f"{e.arrival_altitude_mm / 1000:.2f} m, neck {e.pre_neck_mm / 1000:+.2f} m in {e.pre_neck_s} s")
        assert line in text


def test_a_show_without_a_plan_gets_no_return_home_block(singapore16):
    bare = dataclasses.replace(singapore16, contingency=None)
    assert window_entries(bare, 0, SCALE) == []
    files, _ = export_skyb(bare)
    f = skyb.decode_skyb(files[0])
    assert f.rth_plan is None and f.trajectory is not None


_entry = st.builds(
    skyb.RthEntry, time_s=st.integers(0, 2000), action=st.just(skyb.RTH_GO_TO), target=st.just(0),
    duration_s=st.integers(0, 10_000), arrival_altitude_mm=st.integers(-32767, 32767).map(float),
    pre_neck_mm=st.integers(-32767, 32767).map(float), pre_neck_s=st.integers(0, 10_000),
    pre_delay_s=st.integers(0, 600), post_delay_s=st.integers(0, 600))


@settings(max_examples=60, deadline=None)
@given(st.lists(_entry, max_size=12), st.integers(1, 127))
def test_encoded_entries_read_back_exactly(entries, scale):
    entries = sorted(entries, key=lambda e: e.time_s)
    entries = [dataclasses.replace(e, arrival_altitude_mm=e.arrival_altitude_mm * scale,
                                   pre_neck_mm=e.pre_neck_mm * scale) for e in entries]
    body = skyb.encode_rth_block(np.array([[1.0, -2.0, 0.0]]) * scale, entries, scale, 3000.0)
    data = skyb.encode_skyb([(skyb.BLOCK_RTH, body)])
    assert skyb.decode_skyb(data).rth_plan.entries == tuple(entries)


def test_of_windows_ending_within_one_second_the_last_ones_entry(singapore16):
    plan = singapore16.contingency
    k = next(k for k, w in enumerate(plan.return_windows) if w.abort_to_s == 45.0)
    w, later = plan.return_windows[k], plan.return_windows[k + 1]
    split = (dataclasses.replace(w, abort_to_s=44.6, picks=later.picks.copy()),
             dataclasses.replace(w, abort_from_s=44.6))
    windows = plan.return_windows[:k] + split + plan.return_windows[k + 1:]
    show = dataclasses.replace(singapore16, contingency=dataclasses.replace(plan, return_windows=windows))
    got = {we.entry.time_s: we for we in window_entries(show, 0, SCALE)}
    assert len(got) == len(window_entries(singapore16, 0, SCALE))
    assert got[45].window == k + 1 and got[45].departure == plan.departures[int(w.picks[0])]
    assert got[45].entry == next(we.entry for we in window_entries(singapore16, 0, SCALE) if we.entry.time_s == 45)
