"""Formation motions: exact joins, rigid turns, fountains within limits, clear errors."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import PPoly

from choreography.compile import compile_show
from choreography.errors import SeparationError, ShowSourceError
from choreography.formations import shape_points
from choreography.motions import fountain_min_period, hermite_coeffs, plan_motion
from choreography.source import Motion, Shape, VehicleLimits, parse_show
from choreography.trajectories import TransitionTooShort

LIM = VehicleLimits(6.0, 2.5, 2.0, 3.0, 10.0, 1500.0)
CENTER = np.array([0.0, 0.0, 30.0])


def _pp(plan, i):
    return PPoly(plan.coeffs[:, :, i, :], plan.breaks)


def test_hermite_pieces_match_both_ends():
    rng = np.random.default_rng(0)
    h = np.array([0.3, 1.0])
    ends = [rng.normal(size=(2, 3)) for _ in range(6)]
    c = hermite_coeffs(h, *ends)
    for k in range(2):
        pp = PPoly(c[:, k:k + 1], [0.0, h[k]])
        for d, (start, end) in enumerate(((0, 3), (1, 4), (2, 5))):
            f = pp.derivative(d) if d else pp
            assert np.allclose(f(0.0), ends[start][k]) and np.allclose(f(h[k]), ends[end][k])


def test_ferris_wheel_turn_is_rigid_timed_and_at_rest():
    slots = shape_points(Shape("circle", tuple(CENTER), plane="xz", count=16, radius=12.0))
    plan = plan_motion(Motion("rotate", axis=(0.0, 1.0, 0.0), turns=0.5), slots, CENTER, 40.0, 30.0, LIM, "wheel")
    assert plan.breaks[0] == 40.0 and plan.breaks[-1] == pytest.approx(70.0)
    assert plan.rigid
    t = np.linspace(40.0, 70.0, 3001)
    pos = np.stack([_pp(plan, i)(t) for i in range(16)], axis=1)
    # Every drone stays on the wheel (the Hermite pieces' error is far below a millimetre).
    assert np.abs(np.linalg.norm(pos - CENTER, axis=-1) - 12.0).max() < 1e-6
    d0 = np.linalg.norm(slots[:, None] - slots[None], axis=-1)
    d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
    assert np.abs(d - d0[None]).max() < 2e-6
    # Half a turn maps drone i onto the slot opposite.
    assert np.allclose(plan.end, 2 * CENTER - slots, atol=1e-9)
    for i in (0, 5):
        pp = _pp(plan, i)
        assert np.allclose(pp.derivative(1)([40.0, 70.0]), 0, atol=1e-12)
        assert np.allclose(pp.derivative(2)([40.0, 70.0]), 0, atol=1e-12)


def test_rotation_too_fast_names_the_minimum_hold():
    slots = shape_points(Shape("circle", tuple(CENTER), plane="xz", count=16, radius=12.0))
    with pytest.raises(TransitionTooShort, match=r"the rotate needs a hold of at least [\d.]+ s"):
        plan_motion(Motion("rotate", axis=(0.0, 1.0, 0.0), turns=3.0), slots, CENTER, 0.0, 10.0, LIM, "wheel")


def test_fountain_keeps_limits_and_returns_to_its_slots():
    slots = shape_points(Shape("line", tuple(CENTER), plane="xz", count=9, length=24.0))
    motion = Motion("fountain", height=5.0, spread=2.0, cycles=2, stagger=3.0)
    plan = plan_motion(motion, slots, CENTER, 100.0, 30.0, LIM, "fountain")
    assert not plan.rigid and np.allclose(plan.end, slots)
    t = np.linspace(100.0, 130.0, 30001)
    for i in range(9):
        pp = _pp(plan, i)
        v, a = pp.derivative(1)(t), pp.derivative(2)(t)
        assert np.hypot(v[:, 0], v[:, 1]).max() <= LIM.max_speed_xy + 1e-6
        assert np.abs(v[:, 2]).max() <= LIM.max_speed_down + 1e-6
        assert np.linalg.norm(a, axis=1).max() <= LIM.max_accel + 1e-6
        assert pp(t)[:, 2].max() == pytest.approx(slots[i, 2] + 5.0, abs=0.01)
    # The outermost drones start `stagger` seconds after the centre one.
    centre, outer = _pp(plan, 4), _pp(plan, 0)
    assert np.linalg.norm(outer(101.0) - slots[0]) < 1e-9 and np.linalg.norm(centre(101.0) - slots[4]) > 1e-3


def test_fountain_period_too_short_is_refused_with_the_minimum():
    slots = shape_points(Shape("line", tuple(CENTER), plane="xz", count=5, length=12.0))
    p_min = fountain_min_period(8.0, 0.0, LIM)
    with pytest.raises(ValueError, match=rf"use period >= {math.ceil(p_min * 100) / 100:.2f}"):
        plan_motion(Motion("fountain", height=8.0, period=p_min * 0.5), slots, CENTER, 0.0, 60.0, LIM, "f")


def test_path_motion_is_an_exact_translation():
    slots = shape_points(Shape("grid", tuple(CENTER), plane="xz", rows=2, cols=3, spacing=(4.0, 4.0)))
    wp = ((0.0, 0.0, 0.0), (8.0, 4.0, 3.0), (0.0, 8.0, 0.0))
    plan = plan_motion(Motion("path", waypoints=wp), slots, CENTER, 10.0, 25.0, LIM, "path")
    assert plan.rigid and plan.breaks[-1] == pytest.approx(35.0)
    assert np.allclose(plan.end, slots + [0.0, 8.0, 0.0], atol=1e-9)
    t = np.linspace(10.0, 35.0, 2001)
    base = _pp(plan, 0)(t) - slots[0]
    for i in range(1, len(slots)):
        assert np.allclose(_pp(plan, i)(t) - slots[i], base, atol=1e-12)
    with pytest.raises(TransitionTooShort, match="the path needs a hold of at least"):
        plan_motion(Motion("path", waypoints=wp), slots, CENTER, 10.0, 3.0, LIM, "path")


MOVING = """\
[[formation]]
name = "wheel"
at = 25.0
hold = 20.0
shape = { kind = "circle", count = 4, radius = 5.0, center = [0, 0, 15] }
lights = { color = "red" }
motion = MOTION
"""


def test_compiled_motion_joins_are_c2(write_show):
    show = compile_show(parse_show(write_show(MOVING.replace("MOTION", '{ kind = "rotate", axis = "y", turns = 1 }'))))
    for tr in show.trajectories:
        pp = tr.ppoly()
        inner = tr.breaks[1:-1]
        for k in range(3):
            f = pp.derivative(k) if k else pp
            assert np.allclose(f(inner - 1e-9), f(inner + 1e-9), atol=1e-6 * 10 ** k)
    assert show.validation.passed


def test_motion_leaving_the_zone_names_the_formation(write_show):
    path = write_show(MOVING.replace("MOTION", '{ kind = "path", waypoints = [[0, 0, 0], [0, 0, 44]] }')
                      .replace("hold = 20.0", "hold = 60.0"))
    with pytest.raises(ShowSourceError, match=r"formation\[1\]\.motion: formation\[1\] 'wheel': the path leaves "
                                              r"the performance zone"):
        compile_show(parse_show(path))


def test_spiral_that_collides_is_refused(write_show):
    # Pulling every drone 4.9 m in towards the axis squeezes a 5 m ring of four to nothing.
    path = write_show(MOVING.replace("MOTION", '{ kind = "spiral", axis = "y", turns = 0.25, expand = -4.9 }'))
    with pytest.raises(SeparationError, match=r"formation\[1\]\.motion: .*spiral: drones \d and \d come within"):
        compile_show(parse_show(path))


TIGHT = VehicleLimits(6.0, 1.0, 0.8, 3.0, 10.0, 1500.0)


def _peaks(plan):
    from choreography.validation import limit_excesses, measure_dynamics

    dyn = measure_dynamics(plan.breaks, plan.coeffs, airborne=(plan.breaks[0], plan.breaks[-1]))
    return dyn, limit_excesses(dyn, (TIGHT.max_speed_xy, TIGHT.max_speed_up, TIGHT.max_speed_down,
                                     TIGHT.max_accel, TIGHT.max_jerk), 1e-6)


@settings(max_examples=12, deadline=None)
@given(st.floats(4.0, 20.0), st.floats(-90.0, 90.0), st.floats(0.25, 1.5), st.floats(0.0, 6.0))
def test_polar_minimum_hold_keeps_climb_and_descent_for_any_axis(radius, tilt_deg, turns, rise):
    # The minimum hold a rotate or spiral names is one that keeps every limit, climb and descent included.
    tilt = math.radians(tilt_deg)
    axis = (0.0, math.cos(tilt), math.sin(tilt))
    slots = shape_points(Shape("circle", tuple(CENTER), plane="xz", count=12, radius=radius,
                               orientation_deg=(tilt_deg, 0.0, 0.0)))
    motion = Motion("spiral", axis=axis, turns=turns, rise=rise)
    with pytest.raises(TransitionTooShort) as exc:
        plan_motion(motion, slots, CENTER, 0.0, 1.0, TIGHT, "wheel")
    need = exc.value.min_duration_s
    dyn, excesses = _peaks(plan_motion(motion, slots, CENTER, 0.0, need, TIGHT, "wheel"))
    assert excesses == []


def test_ferris_wheel_with_tight_climb_limits_compiles_at_the_suggested_hold(write_show, tmp_path):
    # A Ferris wheel of 16 on a 12 m rim, climb 1.0 m/s and descent 0.8 m/s: the rim speed is bounded by the
    # descent, so half a turn needs at least pi * 12 / 0.8 = 47.1 s (plus speeding up and slowing down).
    wheel = ('[[formation]]\nname = "wheel"\nat = 40.0\nhold = HOLD\n'
             'shape = { kind = "circle", count = 16, radius = 12.0, center = [0, 0, 25], plane = "xz" }\n'
             'motion = { kind = "rotate", axis = [0, 1, 0], turns = 0.5 }\n')
    path = write_show(wheel.replace("HOLD", "10.0"), drones=16, rows=4, cols=4)
    text = path.read_text().replace("max_speed_up = 2.5", "max_speed_up = 1.0").replace(
        "max_speed_down = 2.0", "max_speed_down = 0.8")
    path.write_text(text)
    with pytest.raises(TransitionTooShort, match=r"formation\[1\]\.hold: .*needs a hold of at least ([\d.]+) s") as exc:
        compile_show(parse_show(path))
    need = float(re.search(r"at least ([\d.]+) s", str(exc.value)).group(1))
    assert math.pi * 12.0 / 0.8 < need < 50.0
    path.write_text(text.replace("hold = 10.0", f"hold = {need - 0.5:.2f}"))
    with pytest.raises(TransitionTooShort, match=rf"needs a hold of at least {need:.2f} s"):
        compile_show(parse_show(path))
    path.write_text(text.replace("hold = 10.0", f"hold = {need:.2f}"))
    show = compile_show(parse_show(path))
    assert show.validation.passed
    assert show.validation.peak_speed_down_mps <= 0.8 + 1e-6 and show.validation.peak_speed_up_mps <= 1.0 + 1e-6


def test_path_in_segments_stops_at_every_waypoint_and_fills_the_hold():
    slots = shape_points(Shape("grid", tuple(CENTER), plane="xy", rows=2, cols=2, spacing=(4.0, 4.0)))
    wp = ((0.0, 0.0, 0.0), (10.0, 0.0, 0.0), (10.0, 8.0, 0.0))
    motion = Motion("path", waypoints=wp, style="segments")
    with pytest.raises(TransitionTooShort, match=r"the path needs a hold of at least ([\d.]+) s") as exc:
        plan_motion(motion, slots, CENTER, 10.0, 1.0, LIM, "path")
    hold = exc.value.min_duration_s * 1.2
    plan = plan_motion(motion, slots, CENTER, 10.0, hold, LIM, "path")
    assert plan.breaks[-1] == pytest.approx(10.0 + hold) and plan.rigid
    assert np.allclose(plan.end, slots + wp[-1], atol=1e-8)
    pp = _pp(plan, 0)
    t = np.linspace(10.0, 10.0 + hold, 20001)
    pos = pp(t)
    # Straight legs: the corner is reached exactly (it stops there), and nothing strays off the legs.
    assert np.linalg.norm(pos - (slots[0] + wp[1]), axis=1).min() < 1e-6
    assert np.abs(pos[:, 2] - slots[0, 2]).max() < 1e-6
    v = pp.derivative(1)(t)
    assert np.hypot(v[:, 0], v[:, 1]).max() <= LIM.max_speed_xy + 1e-9
    assert np.linalg.norm(pp.derivative(2)(t), axis=1).max() <= LIM.max_accel + 1e-9
