"""The plan on shows at tight spacing: every window proven, waits bounded, failures named."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from choreography.compile import compile_show
from choreography.contingency.plan import PlanOptions, departure_instants, plan_contingency
from choreography.contingency.proof import Nominal, prove_plan
from choreography.errors import ContingencyError
from choreography.showfile import ROUTE_KINDS, route_trajectory
from choreography.source import parse_show
from tests.conftest import show_text


def test_tight_walls_and_a_ring_get_a_proven_plan(walls_tight):
    plan = walls_tight.contingency
    seg = walls_tight.segments
    assert plan is not None and plan.separation_m == walls_tight.min_separation_m == 1.5
    for kind in ROUTE_KINDS:
        ws = plan.windows(kind)
        assert ws[0].abort_from_s == 0.0 and ws[-1].abort_to_s == pytest.approx(seg.landing_start_s)
        assert all(a.abort_to_s == b.abort_from_s for a, b in zip(ws, ws[1:]))
        assert plan.max_delay_s(kind) <= 60.0
        for w in ws:
            for p in set(w.picks.tolist()):
                assert plan.departures[p].kind == kind and plan.departures[p].depart_s >= w.abort_to_s - 1e-9
    for r in plan.results:
        assert r.distance_m >= plan.separation_m - 1e-6, r
    proof = prove_plan(walls_tight)
    assert proof.passed, proof.failure_lines(plan)


def test_every_route_joins_the_show_exactly_and_ends_down(walls_tight):
    plan = walls_tight.contingency
    for kind in ROUTE_KINDS:
        for t in (3.0, 26.0, 50.0, 79.0, 101.0):
            for i in (0, 11, 23):
                dep, tr = route_trajectory(walls_tight, kind, i, t)
                show = walls_tight.trajectories[i]
                d = dep.depart_s
                for der in range(3):                           # the C2 join: position, velocity, acceleration
                    assert np.allclose(tr.evaluate(d, der), show.evaluate(d, der), atol=1e-9), (kind, t, i, der)
                end = tr.evaluate(tr.breaks[-1])
                assert end[2] == pytest.approx(0.0, abs=1e-9)
                if kind == "return":
                    assert np.allclose(end, walls_tight.home[i], atol=1e-9)
                assert np.allclose(tr.evaluate(tr.breaks[-1], 1), 0.0, atol=1e-9)


def test_windows_are_short_where_the_fleet_can_leave(walls_tight):
    plan = walls_tight.contingency
    # In the held wall (20-32 s) every drone leaves within one window of its abort.
    for kind in ROUTE_KINDS:
        k = plan.window_index(kind, 26.0)
        w = plan.windows(kind)[k]
        deps = {plan.departures[p].depart_s for p in w.picks.tolist()}
        assert max(deps) - w.abort_from_s <= 2 * plan.window_s + 1e-9


def test_departure_instants_include_rests_and_cut_long_stretches(walls_tight):
    seg = walls_tight.segments
    inst = departure_instants(Nominal(walls_tight), seg.takeoff_end_s, seg.landing_start_s, 5.0)
    assert inst[0] == pytest.approx(seg.takeoff_end_s) and inst[-1] == pytest.approx(seg.landing_start_s)
    assert max(np.diff(inst)) <= 5.0 + 1e-9
    for f in walls_tight.formations:                          # every formation's arrival is an instant
        assert min(abs(np.array(inst) - f.at_s)) < 1e-6


def test_pads_closer_than_the_contingency_separation_are_refused(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(show_text('''
        [[formation]]
        at = 20.0
        hold = 4.0
        shape = { kind = "grid", rows = 2, cols = 2, spacing = 4.0, center = [0, 0, 15], plane = "xz" }
        ''').replace("min_altitude = 2.5", "min_altitude = 2.5\ncontingency_separation = 3.5"))
    with pytest.raises(ContingencyError, match=r"pads 1 and 2 are 3\.00 m apart.*contingency_separation = 3\.5"):
        compile_show(parse_show(path))


def test_a_plan_that_cannot_be_proven_fails_naming_drone_window_and_pair(tmp_path):
    # Formations 4 m apart but routes required to keep 5 m: the fleet leaving together (rigidly) can
    # never be proven, so every window fails; the compile names a drone, its window and the pair.
    path = tmp_path / "s.toml"
    path.write_text(show_text('''
        [[formation]]
        at = 20.0
        hold = 4.0
        shape = { kind = "grid", rows = 2, cols = 2, spacing = 4.0, center = [0, 0, 15], plane = "xz" }
        ''').replace("spacing = 3.0, center = [0, -20, 0]", "spacing = 6.0, center = [0, -20, 0]")
        .replace("min_altitude = 2.5", "min_altitude = 2.5\ncontingency_separation = 5.0\ncontingency_delay = 10"))
    with pytest.raises(ContingencyError, match=r"window \d+ \(abort instants .*drone \d+.*within .* of drone \d+"):
        compile_show(parse_show(path))


def test_trace_tells_which_instants_were_dropped(walls_tight):
    trace: list = []
    opts = PlanOptions(1.5, window_s=5.0, descent_resolution_s=60.0)
    short = dataclasses.replace(walls_tight, segments=dataclasses.replace(walls_tight.segments,
                                                                          landing_start_s=44.0))
    plan = plan_contingency(short, opts, trace=trace)
    assert plan.return_windows[-1].abort_to_s == pytest.approx(44.0)
    kinds = {k for k, _, _ in trace}
    assert kinds == {"return", "landing"}
    # Mid-transition instants are where drones cannot leave at once (they fly the show on).
    assert any("can leave here" in what for _, _, what in trace)


def _holds(show) -> list[tuple[float, int, int]]:
    """Every hold inside a return route of the plan: (seconds, window, drone number)."""
    plan = show.contingency
    out = []
    for k, w in enumerate(plan.return_windows):
        for i, p in enumerate(w.picks.tolist()):
            shape = plan.shapes[plan.departures[p].shape]
            end = shape.glide_s + shape.join_s
            for leg in shape.legs:
                out.append((leg.t0_s - end, k, i + 1))
                end = leg.t0_s + leg.duration_s
    return out


def test_a_route_holds_only_until_its_way_on_is_clear(singapore16):
    # The slow return variants used to hold beside the formation (or over the pad) until the show had
    # landed: drone 1 aborting in (30.38, 35.19] s waited about 246 s on its layer. The hold now ends once
    # the rest of the route is clear of the show.
    plan = singapore16.contingency
    k = plan.window_index("return", 33.0)
    held = [h for h, w, drone in _holds(singapore16) if w == k and drone == 1]
    assert max(held) < 30.0
    assert max(h for h, _, _ in _holds(singapore16)) < 0.5 * (singapore16.segments.end_s - 35.19)
    assert prove_plan(singapore16).passed


def test_the_compiled_closest_approaches_are_the_ones_proven_again(singapore16):
    # Windows merged at compile time keep the proof `validate` computes for the merged window.
    again = prove_plan(singapore16).closest
    for r in singapore16.contingency.results:
        assert r == again[r.scenario], r.scenario


def test_a_formation_that_cannot_survive_rtk_loss_is_named_with_the_spacing_it_needs(tmp_path):
    # A wall in a zone 8 m deep: a return on the backup GPS must step out 1.5 + 3 m and cannot.
    path = tmp_path / "s.toml"
    path.write_text(show_text('''
        [[formation]]
        name = "thin wall"
        at = 20.0
        hold = 6.0
        shape = { kind = "grid", rows = 2, cols = 2, spacing = 1.5, center = [0, 0, 15], plane = "xz" }
        ''').replace("center = [0, -20, 0]", "center = [0, 0, 0]").replace("performance = [80, 80, 60]",
                                                                         "performance = [80, 8, 60]"))
    with pytest.raises(ContingencyError, match=r"formation 'thin wall'.* cannot survive RTK loss: drone \d+ can step out only .* need "
                                               r"4\.50 m spacing"):
        compile_show(parse_show(path))


def test_a_failed_window_is_numbered_from_1_and_names_the_line_of_its_part_of_the_show(tmp_path):
    # Pads 6 m apart, routes required to keep 5 m: the first window (the take-off) fails. Windows count
    # from 1 like every index a user sees, and the message starts at the show-file line of the take-off.
    path = tmp_path / "s.toml"
    text = show_text('''
        [[formation]]
        at = 20.0
        hold = 4.0
        shape = { kind = "grid", rows = 2, cols = 2, spacing = 4.0, center = [0, 0, 15], plane = "xz" }
        ''').replace("spacing = 3.0, center = [0, -20, 0]", "spacing = 6.0, center = [0, -20, 0]")\
        .replace("min_altitude = 2.5", "min_altitude = 2.5\ncontingency_separation = 5.0\ncontingency_delay = 10")
    path.write_text(text)
    line = next(k for k, row in enumerate(text.splitlines(), 1) if row.strip().startswith("altitude"))
    with pytest.raises(ContingencyError) as err:
        compile_show(parse_show(path))
    msg = str(err.value)
    assert msg.startswith(f"{path}:{line}: takeoff.altitude: contingency plan: return window 1 (abort instants "
                          "0.0-"), msg
    assert "window 0" not in msg and msg.endswith("(during the take-off (0.00-5.13 s))"), msg


def test_a_window_in_a_formation_names_that_formation_at_its_line(tmp_path, monkeypatch):
    # Where a window's abort instants fall in a formation's hold, the message names it (formation[2],
    # counted from 1) at the line of its hold; across two parts of the show, both.
    import choreography.contingency.plan as plan_module

    path = tmp_path / "s.toml"
    text = show_text('''
        [[formation]]
        name = "wide"
        at = 20.0
        hold = 6.0
        shape = { kind = "grid", rows = 2, cols = 2, spacing = 6.0, center = [0, 0, 15], plane = "xz" }

        [[formation]]
        name = "tight"
        at = 40.0
        hold = 6.0
        shape = { kind = "grid", rows = 2, cols = 2, spacing = 4.0, center = [0, 0, 15], plane = "xz" }
        ''')
    path.write_text(text)
    hold_lines = [k for k, row in enumerate(text.splitlines(), 1) if row.strip().startswith("hold")]

    def refuse(span):
        def plan(show, options, on_progress=None, trace=None):
            raise ContingencyError("contingency plan: return window 7 (abort instants ...): drone 2: ...", span)
        return plan

    monkeypatch.setattr(plan_module, "plan_contingency", refuse((41.0, 44.0)))
    with pytest.raises(ContingencyError) as err:
        compile_show(parse_show(path))
    assert str(err.value).startswith(f"{path}:{hold_lines[1]}: formation[2].hold: contingency plan: return window 7"), \
        str(err.value)
    assert str(err.value).endswith("(during the hold of formation[2] 'tight' (40.00-46.00 s))"), str(err.value)
    monkeypatch.setattr(plan_module, "plan_contingency", refuse((24.0, 30.0)))
    with pytest.raises(ContingencyError, match=r"^.*formation\[1\]\.hold: .*\(from the hold of formation\[1\] 'wide' "
                                               r"\(20\.00-26\.00 s\) to the transition to formation\[2\] 'tight'"):
        compile_show(parse_show(path))


def test_two_drones_leaving_together_on_different_shapes_are_put_on_one():
    # Drones 1-3 picked the instant's first shape (departure 0), drone 4 a repair shape of the same instant
    # (departure 1): their routes are timed differently and meet. The drone on the less shared pick flies
    # the other's shape where it can (drone 4 here), not the lower-numbered one a later instant.
    from choreography.contingency.plan import _delay_pairs, _Option
    from choreography.contingency.proof import Failure
    from choreography.showfile import RouteDeparture

    deps = [RouteDeparture("return", 10.0, 0), RouteDeparture("return", 10.0, 1), RouteDeparture("return", 15.0, 2)]
    opt = [_Option(k, None) for k in range(3)]
    picks = np.array([0, 0, 0, 1])
    meet = [Failure("fleet return", 0, 3, 12.0, 0.1, "to layer")]
    choices = [[opt[0], opt[2]]] * 3 + [[opt[1], opt[0], opt[2]]]
    slot = [0, 0, 0, 0]
    assert _delay_pairs(meet, picks, choices, slot, deps)
    assert slot == [0, 0, 0, 1] and picks.tolist() == [0, 0, 0, 1]        # drone 4 on departure 0; picks kept
    # Where neither can fly the other's shape, the one on the less shared pick waits for a later instant.
    choices = [[opt[0], opt[2]]] * 3 + [[opt[1], opt[2]]]
    slot = [0, 0, 0, 0]
    assert _delay_pairs(meet, picks, choices, slot, deps)
    assert slot == [0, 0, 0, 1]
    # Departures at different instants: the one that left first waits (as before).
    deps2 = [RouteDeparture("return", 9.0, 0), *deps[1:]]
    slot = [0, 0, 0, 0]
    assert _delay_pairs(meet, picks, [[opt[0], opt[2]]] * 3 + [[opt[1], opt[2]]], slot, deps2)
    assert slot == [1, 0, 0, 0]


def test_a_window_whose_shape_sharing_rounds_do_not_settle_tries_delays_alone(monkeypatch):
    # Two drones leave at 10 s on different shapes (departures 0 and 1) and meet; a later instant (15 s,
    # departure 2) works for both. Here the fleet proves only with drone 1 waiting while drone 2 keeps its
    # own shape (picks [2, 1]): the shape-sharing rounds never try that, the rounds that only delay do.
    # (The 100-drone bench show lost its plan this way when shape sharing came in.)
    from types import SimpleNamespace

    from choreography.contingency import plan as plan_mod
    from choreography.contingency.plan import _Option, _window
    from choreography.contingency.proof import Failure, WindowProof
    from choreography.showfile import RouteDeparture

    deps = [RouteDeparture("return", 10.0, 0), RouteDeparture("return", 10.0, 1), RouteDeparture("return", 15.0, 2)]
    ok = {0: [True, True], 1: [False, True], 2: [True, True]}
    opt = [_Option(k, SimpleNamespace(ok=np.array(ok[k]))) for k in range(3)]
    at = [[opt[1], opt[0]], [opt[2]]]                       # drone 1: [0, 2]; drone 2: [1, 0, 2]
    proven = []

    def fleet(nominal, kind, index, opened, closes, picks, choices, departures, shapes, options):
        proven.append(picks.tolist())
        if picks.tolist() == [2, 1]:
            return WindowProof(index)
        return WindowProof(index, failures=[Failure("fleet return", 0, 1, 12.0, 0.2, "to layer")])

    monkeypatch.setattr(plan_mod, "_fleet", fleet)
    nominal = SimpleNamespace(show=SimpleNamespace(trajectories=[None, None]))
    got = _window(nominal, "return", 0, 10.0, 12.0, [10.0, 15.0], at, 0, deps, [],
                  PlanOptions(separation_m=1.5))
    assert not isinstance(got, str), got
    assert got[0].picks.tolist() == [2, 1]
    assert proven[0] == [0, 1] and proven[1] == [0, 0]      # the shape-sharing round came first
    assert len(proven) == len({tuple(p) for p in proven})   # no set of picks proven twice
