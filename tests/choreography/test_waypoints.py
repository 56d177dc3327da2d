"""Transitions through `via` points: every drone keeps its offset at the via points, arrives on time, within limits."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import PPoly

from choreography.compile import compile_show
from choreography.errors import SeparationError, ShowSourceError
from choreography.source import VehicleLimits, parse_show
from choreography.timing import PathsTooShort
from choreography.trajectories import TransitionTooShort
from choreography.waypoints import plan_via, via_waypoints
from tests.choreography.test_transitions import _assert_c2_at_every_break, _dense_min_distance

LIM = VehicleLimits(6.0, 2.5, 2.0, 3.0, 10.0, 1500.0)


@settings(max_examples=4, deadline=None)
@given(st.integers(0, 10**6), st.integers(1, 3), st.floats(1.0, 1.5))
def test_via_plan_passes_every_drone_through_its_offset_via_points(seed, m, stretch):
    rng = np.random.default_rng(seed)
    start = np.column_stack([np.arange(4) * 3.0, np.zeros(4), np.full(4, 10.0)])
    centre = np.array([20.0, 0.0, 15.0])
    goals = centre + np.array([[-2.0, 0, -2], [2, 0, -2], [-2, 0, 2], [2, 0, 2]])
    via = rng.uniform([0, -10, 12], [20, 10, 30], (m, 3))
    with pytest.raises(PathsTooShort) as exc:
        plan_via(start, goals, centre, via, LIM, 5.0, 0.5)
    window = exc.value.min_duration_s * stretch
    plan = plan_via(start, goals, centre, via, LIM, 5.0, window)
    assert plan.breaks[0] == 5.0 and plan.breaks[-1] == pytest.approx(5.0 + window)
    wp = via_waypoints(start, goals, centre, via)
    t = np.linspace(5.0, 5.0 + window, 4001)
    for i in range(4):
        pp = PPoly(plan.coeffs[:, :, i, :], plan.breaks)
        assert np.allclose(pp([5.0, 5.0 + window]), [start[i], goals[i]], atol=1e-9)
        assert np.allclose(pp.derivative(1)([5.0, 5.0 + window]), 0, atol=1e-9)
        pos = pp(t)
        for p in wp[i, 1:-1]:       # every via point (offset by the drone's slot) is flown through closely
            assert np.linalg.norm(pos - p, axis=1).min() < 0.05 + 1e-3
        v, a, j = (pp.derivative(k)(t) for k in (1, 2, 3))
        assert np.hypot(v[:, 0], v[:, 1]).max() <= LIM.max_speed_xy + 1e-6
        assert v[:, 2].max() <= LIM.max_speed_up + 1e-6 and (-v[:, 2]).max() <= LIM.max_speed_down + 1e-6
        assert np.linalg.norm(a, axis=1).max() <= LIM.max_accel + 1e-6
        assert np.linalg.norm(j, axis=1).max() <= LIM.max_jerk + 1e-6
    # The offsets between drones are kept at the via points: the formation flies its shape there.
    assert np.allclose(wp[:, 1:-1] - wp[:1, 1:-1], (goals - goals[0])[:, None], atol=1e-12)


ARCH = """\
[[formation]]
name = "square"
at = 15
hold = 5
shape = { kind = "grid", rows = 2, cols = 2, spacing = 4.0, center = [0, 0, 15] }

[[formation]]
name = "arch"
at = AT
shape = { kind = "grid", rows = 2, cols = 2, spacing = 4.0, center = [20, 0, 15] }
via = [[5, 0, 25], [15, 0, 25]]
"""


def test_via_transition_compiles_and_too_little_time_names_the_earliest_at(write_show):
    with pytest.raises(TransitionTooShort, match=r"formation\[2\]\.at: .*set at >= ([\d.]+)") as exc:
        compile_show(parse_show(write_show(ARCH.replace("AT", "22"))))
    earliest = float(re.search(r"set at >= ([\d.]+)", str(exc.value)).group(1))
    show = compile_show(parse_show(write_show(ARCH.replace("AT", f"{earliest}"))))
    assert show.validation.passed
    # The formation's centre went over the arch (straight, it would stay at 15 m).
    t = np.linspace(20.0, earliest, 400)
    z = np.array([[tr.ppoly()(tt)[2] for tr in show.trajectories] for tt in t]).mean(axis=1)
    assert z.max() > 22.0


def test_via_must_be_points(write_show):
    with pytest.raises(ShowSourceError, match=r"formation\[2\]\.via\[\d\]: expected \[x, y, z\]"):
        parse_show(write_show(ARCH.replace("AT", "40").replace("[[5, 0, 25], [15, 0, 25]]", "[[5, 0]]")))


def test_path_style_must_be_known(write_show):
    text = ARCH.replace("AT", "40").replace("via = [[5, 0, 25], [15, 0, 25]]",
                                          'hold = 10\nmotion = { kind = "path", waypoints = [[0, 0, 0], [0, 5, 0]], '
                                          'style = "curvy" }')
    with pytest.raises(ShowSourceError, match=r"formation\[2\]\.motion\.style: expected one of 'smooth', 'segments'"):
        parse_show(write_show(text))


def _slot_of(show, t: float, slots: np.ndarray) -> np.ndarray:
    pos = show.positions_at(t)
    d = np.linalg.norm(pos[:, None] - slots[None], axis=-1)
    assert d.min(axis=1).max() < 1e-6                       # every drone on a slot
    return np.argmin(d, axis=1)


def _within_limits(show, t0: float, t1: float) -> None:
    t = np.arange(t0, t1, 0.01)
    v, a, j = (np.stack([tr.evaluate(t, k) for tr in show.trajectories]) for k in (1, 2, 3))
    assert np.hypot(v[..., 0], v[..., 1]).max() <= 6.0 + 1e-9
    assert v[..., 2].max() <= 2.5 + 1e-9 and (-v[..., 2]).max() <= 2.0 + 1e-9
    assert np.linalg.norm(a, axis=-1).max() <= 3.0 + 1e-9 and np.linalg.norm(j, axis=-1).max() <= 10.0 + 1e-9


TURN = """\
[[formation]]
name = "square"
at = 15
hold = 5
shape = { kind = "grid", rows = 2, cols = 2, spacing = 4.0, center = [0, 0, 15] }

[[formation]]
name = "turned"
at = 45
hold = 5
shape = { kind = "grid", rows = 2, cols = 2, spacing = 4.0, center = [20, 0, 15], orientation = [0, 0, 180] }
via = [[10, 8, 20]]
"""


def test_via_transition_keeps_the_mapping_and_staggers_the_crossing_it_makes(write_show):
    from choreography.formations import shape_points

    src = parse_show(write_show(TURN))
    first, second = (shape_points(f.shape) for f in src.formations)
    optimal = compile_show(src)
    assert optimal.validation.passed
    assert not any("stagger" in n for n in optimal.validation.notes if "'turned'" in n)
    kept_src = parse_show(write_show(TURN + 'transition = { assignment = "keep" }\n', name="keep.toml"))
    kept = compile_show(kept_src)
    assert kept.validation.passed
    before = _slot_of(kept, 20.0, first)
    assert np.array_equal(_slot_of(kept, 45.0, second), before)                 # slot k to the drone of slot k
    assert not np.array_equal(_slot_of(optimal, 45.0, second), _slot_of(optimal, 20.0, first))
    # Kept, the legs cross: the compiler staggers the departures (no re-assignment, no detour) and says so.
    note = next(n for n in kept.validation.notes if "'turned'" in n and "staggered departures (" in n)
    assert "via 1 point(s)" in note and "clear the conflict of drones" in note
    assert _dense_min_distance(kept, 20.0, 45.0) >= 1.5 - 1e-9
    _within_limits(kept, 20.0, 45.0)
    # Every drone still flies its own via point (offset by its slot), late or not.
    for i, k in enumerate(before):
        p = np.stack([kept.trajectories[i].evaluate(t) for t in np.arange(20.0, 45.0, 0.01)])
        target = np.array([10.0, 8.0, 20.0]) + second[k] - np.array([20.0, 0.0, 15.0])
        assert np.linalg.norm(p - target, axis=1).min() < 0.05 + 1e-3


def test_via_transition_conflict_with_no_time_to_stagger_names_the_via_key(write_show):
    path = write_show(TURN.replace("via = [[10, 8, 20]]", "via = [[10, 0, 15]]")
                      + 'transition = { assignment = "keep" }\n')
    with pytest.raises(SeparationError) as exc:
        compile_show(parse_show(path))
    msg = str(exc.value)
    line = path.read_text().splitlines().index("via = [[10, 0, 15]]") + 1
    assert msg.startswith(f"{path}:{line}: formation[2].via: formation[2] 'turned': transition from formation[1] "
                          "'square' via 1 point(s): drones ")
    assert "staggered departures do not clear it" in msg and msg.endswith("; move the via points, or remove formation[2].via")
    assert ".at >=" not in msg              # a later at is named only when checked to clear it (not here: paths meet)
    assert len(msg.splitlines()) == 1


def test_designed_staggered_via_transition_leaves_in_order_and_says_the_delay_that_fits(write_show):
    text = TURN + 'transition = { style = "staggered", order = "bottom_first", delay_per_drone = 3.0 }\n'
    show = compile_show(parse_show(write_show(text)))
    assert show.validation.passed
    assert any("via 1 point(s): staggered bottom_first, 2 departure group(s) 3 s apart" in n
               for n in show.validation.notes)
    z = show.positions_at(20.0)[:, 2]
    low, high = z < 15.0, z > 15.0
    moved = np.linalg.norm(show.positions_at(22.5) - show.positions_at(20.0), axis=1)
    assert moved[low].min() > 0.01 and moved[high].max() < 1e-9                   # the bottom row leaves first
    assert _dense_min_distance(show, 20.0, 45.0) >= 1.5 - 1e-9
    _within_limits(show, 20.0, 45.0)
    # Too long a delay for the window: the error gives the at and the largest delay that fit.
    path = write_show(text.replace("delay_per_drone = 3.0", "delay_per_drone = 20.0"), name="slow.toml")
    with pytest.raises(TransitionTooShort) as exc:
        compile_show(parse_show(path))
    m = re.search(r"formation\[2\]\.at: .* set at >= ([\d.]+), or set formation\[2\]\.transition\.delay_per_drone "
                  r"<= ([\d.]+)$", str(exc.value))
    assert m, str(exc.value)
    fits = compile_show(parse_show(write_show(text.replace("delay_per_drone = 3.0", f"delay_per_drone = {m.group(2)}"),
                                              name="fits.toml")))
    assert fits.validation.passed
    later = compile_show(parse_show(write_show(text.replace("delay_per_drone = 3.0", "delay_per_drone = 20.0")
                                               .replace("at = 45", f"at = {m.group(1)}"), name="later.toml")))
    assert later.validation.passed


THROUGH = """\
[[formation]]
name = "square"
at = 15
hold = HOLD1
shape = { kind = "grid", rows = 2, cols = 2, spacing = 4.0, center = [0, 0, 15] }

[[formation]]
name = "over"
at = 35
hold = HOLD2
shape = { kind = "grid", rows = 2, cols = 2, spacing = 4.0, center = [15, 0, 20] }
via = [[8, 0, 26]]

[[formation]]
name = "down"
at = 50
hold = 5
shape = { kind = "grid", rows = 2, cols = 2, spacing = 4.0, center = [25, 0, 15] }
"""


@pytest.mark.parametrize("holds, key_t, name", [((5, 0), 35.0, "over"), ((0, 5), 15.0, "square")])
def test_hold_zero_before_or_after_a_via_transition_flies_through_c2(write_show, holds, key_t, name):
    text = THROUGH.replace("HOLD1", str(holds[0])).replace("HOLD2", str(holds[1]))
    show = compile_show(parse_show(write_show(text)))
    assert show.validation.passed
    assert any(f"'{name}': flown through at up to" in n for n in show.validation.notes), show.validation.notes
    speed = np.array([np.linalg.norm(tr.evaluate(key_t, 1)) for tr in show.trajectories])
    assert speed.min() > 0.3                                    # no stop at the keyframe
    acc = np.array([np.linalg.norm(tr.evaluate(key_t, 2)) for tr in show.trajectories])
    assert acc.max() < 1e-6
    _assert_c2_at_every_break(show)                             # the keyframe included
    # The formation is still reached exactly at its time, and the via point is still flown through.
    f = parse_show(write_show(text, name="again.toml")).formations[0 if name == "square" else 1]
    from choreography.formations import shape_points

    _slot_of(show, key_t, shape_points(f.shape))
    centre = np.mean([np.stack([tr.evaluate(t) for t in np.arange(20.0, 35.0, 0.01)])
                      for tr in show.trajectories], axis=0)
    assert np.linalg.norm(centre - [8.0, 0.0, 26.0], axis=1).min() < 0.05 + 1e-3
    _within_limits(show, 10.0, 50.0)
    assert _dense_min_distance(show, 10.0, 50.0) >= 1.5 - 1e-9


def _random_pieces(rng, k: int, n: int, t0: float):
    breaks = t0 + np.r_[0.0, np.cumsum(rng.uniform(0.3, 3.0, k))]
    return breaks, rng.normal(0.0, 1.0, (6, k, n, 3))


def _eval(breaks, coeffs, t):
    return np.stack([PPoly(coeffs[:, :, i, :], breaks)(t) for i in range(coeffs.shape[2])], axis=1)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10**6), st.floats(-3.0, 3.0))
def test_taylor_shift_is_the_same_polynomial_moved(seed, d):
    from choreography.waypoints import taylor_shift

    c = np.random.default_rng(seed).normal(0.0, 1.0, (6, 4, 3))
    tau = np.linspace(-1.0, 1.0, 7)
    q = taylor_shift(c, d)
    for m in range(4):
        for ax in range(3):
            assert np.allclose(np.polyval(q[:, m, ax], tau), np.polyval(c[:, m, ax], tau + d), atol=1e-8 * 10 ** abs(d))


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10**6), st.integers(1, 5), st.integers(1, 4))
def test_delayed_pieces_fly_each_drones_path_later_and_wait_at_both_ends(seed, k, n):
    from choreography.waypoints import delayed_pieces

    rng = np.random.default_rng(seed)
    local, coeffs = _random_pieces(rng, k, n, 0.0)
    delays = rng.choice([0.0, 5e-10, 1e-9, 0.7, 1.9, 2.5], n)  # 5e-10, 1e-9: breaks merged with another's
    t0, t1 = 10.0, 10.0 + local[-1] + delays.max() + 1.0
    breaks, shifted = delayed_pieces(local, coeffs, t0, t1, delays)
    assert breaks[0] == t0 and breaks[-1] == t1
    t = np.linspace(t0, t1, 501)
    got = _eval(breaks, shifted, t)
    for i in range(n):
        want = PPoly(coeffs[:, :, i, :], local)(np.clip(t - t0 - delays[i], 0.0, local[-1]))
        assert np.allclose(got[:, i], want, atol=1e-7)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10**6), st.integers(1, 5), st.floats(0.2, 4.0))
def test_end_velocities_change_only_the_end_velocities_and_keep_c2(seed, k, span):
    from choreography.waypoints import with_end_velocities

    rng = np.random.default_rng(seed)
    breaks, coeffs = _random_pieces(rng, k, 3, 5.0)
    v0, v1 = rng.normal(0.0, 2.0, (2, 3, 3))
    nb, nc = with_end_velocities(breaks, coeffs, v0, v1, span)
    ends = np.array([breaks[0], breaks[-1]])
    for i in range(3):
        a, b = PPoly(coeffs[:, :, i, :], breaks), PPoly(nc[:, :, i, :], nb)
        assert np.allclose(b(ends), a(ends), atol=1e-9)
        assert np.allclose(b.derivative(1)(ends), a.derivative(1)(ends) + [v0[i], v1[i]], atol=1e-7)
        assert np.allclose(b.derivative(2)(ends), a.derivative(2)(ends), atol=1e-6)
        # The correction joins with zero position, velocity and acceleration: where a was C2, b is too.
        inner = nb[1:-1]
        for m in range(3):
            da, db = (a.derivative(m) if m else a), (b.derivative(m) if m else b)
            jump_a = da(inner + 1e-9) - da(inner - 1e-9)
            jump_b = db(inner + 1e-9) - db(inner - 1e-9)
            assert np.allclose(jump_b, jump_a, atol=1e-5 * 10 ** m)


def test_via_conflict_without_spare_time_names_a_later_at_checked_to_clear_it(write_show):
    kept = TURN + 'transition = { assignment = "keep" }\n'
    with pytest.raises(TransitionTooShort) as exc:
        compile_show(parse_show(write_show(kept.replace("at = 45", "at = 22"))))
    earliest = float(re.search(r"set at >= ([\d.]+)", str(exc.value)).group(1))
    path = write_show(kept.replace("at = 45", f"at = {earliest}"), name="tight.toml")
    with pytest.raises(SeparationError) as exc:
        compile_show(parse_show(path))
    msg = str(exc.value)
    m = re.search(r"; set formation\[2\]\.at >= ([\d.]+) \(staggered departures then clear it\), move the via points, "
                  r"or remove formation\[2\]\.via$", msg)
    assert m, msg
    fixed = compile_show(parse_show(write_show(kept.replace("at = 45", f"at = {m.group(1)}"), name="fixed.toml")))
    assert fixed.validation.passed
    assert any("'turned'" in n and "staggered departures (" in n for n in fixed.validation.notes)
