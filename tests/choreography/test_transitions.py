"""Transitions the designer controls: staggered departures, kept mappings, fly-through, designed landings."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from choreography.compile import compile_show
from choreography.errors import SeparationError, ShowSourceError
from choreography.separation import check_lines
from choreography.source import VehicleLimits, parse_show
from choreography.trajectories import TransitionTooShort, plan_progress
from choreography.transitions import (departure_groups, hermite5, keep_assignment, staggered_pieces,
                                      staggered_positions)
from tests.conftest import ROOT, show_text

LIMITS = VehicleLimits(6.0, 2.5, 2.0, 3.0, 10.0, 1500.0)

# Two drones whose kept legs cross: (-6, 0) -> (6, 0) and (0, -6) -> (0, 4) at 15 m. Synchronised, drone 1 is
# at the crossing at s = 0.5 while drone 2 is 1 m short of it; the optimal assignment would swap the goals.
CROSS = """\
[[formation]]
name = "cross-a"
at = 30
hold = 2
shape = {{ kind = "points", center = [0, 0, 15], points = [[-6, 0, 0], [0, -6, 0]] }}

[[formation]]
name = "cross-b"
at = 50
hold = 2
shape = {{ kind = "points", center = [0, 0, 15], points = [[6, 0, 0], [0, 4, 0]] }}
transition = {{ {transition} }}
"""


def _cross(write_show, transition: str, name: str = "cross.toml"):
    return parse_show(write_show(CROSS.format(transition=transition), name=name, drones=2, rows=1, cols=2))


def _dense_min_distance(show, t0: float, t1: float, step: float = 0.005) -> float:
    t = np.arange(t0, t1, step)
    p = np.stack([tr.evaluate(t) for tr in show.trajectories], axis=1)
    i, j = np.triu_indices(show.n_drones, 1)
    return float(np.linalg.norm(p[:, i] - p[:, j], axis=-1).min())


def _assert_c2_at_every_break(show) -> None:
    """Position, velocity and acceleration agree on both sides of every inner break of every drone."""
    for tr in show.trajectories:
        inner = tr.breaks[1:-1]
        pp = tr.ppoly()
        for k in range(3):
            d = pp.derivative(k) if k else pp
            assert np.allclose(d(inner - 1e-9), d(inner + 1e-9), atol=1e-6 * 10 ** k), k


def _slot_of(show, t: float, slots: np.ndarray) -> np.ndarray:
    pos = show.positions_at(t)
    return np.argmin(np.linalg.norm(pos[:, None] - slots[None], axis=-1), axis=1)


def test_staggered_transition_clears_a_crossing_that_straight_cannot(write_show):
    src = _cross(write_show, 'style = "staggered", order = "nearest_first", delay_per_drone = 8.0, '
                             'assignment = "keep"')
    show = compile_show(src)
    a = np.array([[-6, 0, 15], [0, -6, 15]], dtype=float)
    b = np.array([[6, 0, 15], [0, 4, 15]], dtype=float)
    # The same legs flown synchronised come within 1 m (the exact check).
    assert check_lines(a, b - a, 1.5, lambda s: s).violations
    assert show.validation.passed
    assert _dense_min_distance(show, 32.0, 50.0) >= 1.5 - 1e-9
    # The shorter leg (slot 1) leaves first, the other 8 s later, and both are on their slots at `at`.
    v = np.array([tr.evaluate(33.0, 1) for tr in show.trajectories])
    first = int(np.argmin(np.linalg.norm(_slot_of(show, 32.0, a)[:, None] - np.array([[1]]), axis=1)))
    assert np.linalg.norm(v[first]) > 0.1 and np.linalg.norm(v[1 - first]) < 1e-9
    assert np.allclose(np.sort(show.positions_at(50.0), axis=0), np.sort(b, axis=0), atol=1e-9)
    assert any("staggered nearest_first, 2 departure group(s) 8 s apart" in n for n in show.validation.notes)


def test_keep_keeps_the_previous_mapping(write_show):
    a = np.array([[-6, 0, 15], [0, -6, 15]], dtype=float)
    b = np.array([[6, 0, 15], [0, 4, 15]], dtype=float)
    kept = compile_show(_cross(write_show, 'style = "staggered", order = "nearest_first", delay_per_drone = 8.0, '
                                           'assignment = "keep"'))
    assert np.array_equal(_slot_of(kept, 31.0, a), _slot_of(kept, 51.0, b))
    optimal = compile_show(_cross(write_show, 'style = "straight"', name="opt.toml"))
    assert not np.array_equal(_slot_of(optimal, 31.0, a), _slot_of(optimal, 51.0, b))


def test_a_conflict_is_cleared_by_staggering_before_any_detour(write_show):
    show = compile_show(_cross(write_show, 'assignment = "keep"'))
    notes = " ".join(show.validation.notes)
    assert "staggered departures" in notes and "without a detour" in notes and "detoured" not in notes
    assert _dense_min_distance(show, 32.0, 50.0) >= 1.5 - 1e-9


def test_a_staggered_transition_that_cannot_fit_gives_the_delay_that_would(write_show):
    src = _cross(write_show, 'style = "staggered", order = "nearest_first", delay_per_drone = 16.0')
    with pytest.raises(TransitionTooShort) as exc:
        compile_show(src)
    msg = str(exc.value)
    assert "formation[2].at" in msg and "set at >= " in msg
    most = float(re.search(r"formation\[2\]\.transition\.delay_per_drone <= ([\d.]+)", msg).group(1))
    fixed = _cross(write_show, f'style = "staggered", order = "nearest_first", delay_per_drone = {most}',
                   name="fixed.toml")
    assert compile_show(fixed).validation.passed


FLY = """\
[[formation]]
name = "low line"
at = 25
hold = 2
shape = { kind = "line", length = 9, center = [-8, 0, 12] }

[[formation]]
name = "pass"
at = 35
hold = HOLD
shape = { kind = "line", length = 9, center = [0, 0, 16] }

[[formation]]
name = "high line"
at = HIGH
hold = 3
shape = { kind = "line", length = 9, center = [8, 0, 20] }
"""


def test_hold_zero_flies_through_c2_within_the_limits(write_show):
    show = compile_show(parse_show(write_show(FLY.replace("HOLD", "0").replace("HIGH", "45"))))
    assert show.validation.passed
    assert any("'pass': flown through at up to" in n for n in show.validation.notes)
    slots = np.array([[-4.5 + 3 * k, 0, 16] for k in range(4)])
    pos = show.positions_at(35.0)
    assert np.allclose(np.sort(pos[:, 0]), slots[:, 0], atol=1e-9) and np.allclose(pos[:, 1:], [0, 16], atol=1e-9)
    speed = np.array([np.linalg.norm(tr.evaluate(35.0, 1)) for tr in show.trajectories])
    assert speed.min() > 0.5                                    # no stop at the keyframe
    _assert_c2_at_every_break(show)                             # the keyframe included
    t = np.arange(25.0, 45.0, 0.01)
    v = np.stack([tr.evaluate(t, 1) for tr in show.trajectories])
    a = np.stack([tr.evaluate(t, 2) for tr in show.trajectories])
    j = np.stack([tr.evaluate(t, 3) for tr in show.trajectories])
    assert np.hypot(v[..., 0], v[..., 1]).max() <= 6.0 + 1e-9
    assert v[..., 2].max() <= 2.5 + 1e-9 and (-v[..., 2]).max() <= 2.0 + 1e-9
    assert np.linalg.norm(a, axis=-1).max() <= 3.0 + 1e-9 and np.linalg.norm(j, axis=-1).max() <= 10.0 + 1e-9
    assert _dense_min_distance(show, 25.0, 45.0) >= 1.5 - 1e-9


def test_a_hold_stops_and_a_fly_through_with_no_room_stops_with_a_note(write_show):
    held = compile_show(parse_show(write_show(FLY.replace("HOLD", "1").replace("HIGH", "45"))))
    assert max(np.linalg.norm(tr.evaluate(35.5, 1)) for tr in held.trajectories) < 1e-9
    # A staggered leg out of the formation cannot be joined at speed: the drones stop there, and a note says so.
    staggered = FLY.replace("HOLD", "0").replace("HIGH", "45") + 'transition = { style = "staggered" }\n'
    show = compile_show(parse_show(write_show(staggered, name="staggered.toml")))
    assert max(np.linalg.norm(tr.evaluate(35.0, 1)) for tr in show.trajectories) < 1e-9
    assert any("'pass': hold = 0, but the drones stop there" in n for n in show.validation.notes)


def _touchdowns(show) -> np.ndarray:
    t = np.arange(show.segments.landing_start_s, show.segments.end_s + 1e-9, 0.01)
    z = np.stack([tr.evaluate(t)[:, 2] for tr in show.trajectories])
    return t[np.argmax(z < 1e-6, axis=1)]


LANDING_SHOW = """\
[[formation]]
name = "square"
at = 25
hold = 4
shape = { kind = "grid", rows = 3, cols = 3, spacing = 3, center = [0, 0, 15], plane = "xz" }
"""


@pytest.mark.parametrize("style", ["together", "rings", "staggered"])
def test_landing_styles(write_show, style):
    table = {"together": "", "rings": 'style = "rings"\ndelay = 2\n', "staggered": 'style = "staggered"\ndelay = 1.5\n'}
    path = write_show(LANDING_SHOW + f"\n[landing]\nat = 40\n{table[style]}", drones=9, rows=3, cols=3)
    show = compile_show(parse_show(path))
    assert show.validation.passed
    seg = show.segments
    assert seg.show_end_s == pytest.approx(29.0)
    # The fleet waits in the formation until landing.at.
    assert np.allclose(show.positions_at(39.9), show.positions_at(29.0), atol=1e-9)
    pads = show.home
    for i, tr in enumerate(show.trajectories):
        assert np.allclose(tr.evaluate(seg.end_s), pads[i], atol=1e-9)
        assert np.allclose(tr.evaluate(seg.landing_start_s), pads[i] + [0, 0, 10], atol=1e-9)
    down = _touchdowns(show)
    r = np.hypot(*(pads[:, :2] - pads[:, :2].mean(axis=0)).T)
    if style == "together":
        assert np.ptp(down) < 0.02
    elif style == "rings":
        # Rings 3 m wide (the pad spacing): the centre pad, then edges and corners (3 and 4.2 m out).
        centre, outer = r < 1.0, r > 2.0
        assert np.ptp(down[outer]) < 0.02
        assert down[centre].min() - down[outer].max() == pytest.approx(2.0, abs=0.02)   # outer ring first
    else:
        gaps = np.diff(np.sort(down))
        assert np.allclose(gaps, 1.5, atol=0.02)
        assert down[np.argmax(r)] <= down[np.argmin(r)]             # outer first
    assert any(f"landing: {style} descent" in n for n in show.validation.notes) == (style != "together")


def test_landing_and_transition_keys_are_checked(write_show):
    bad = {
        LANDING_SHOW + "\n[landing]\nat = 20\n": r"landing\.at: .*ends at 29 s; set at >= 29",
        LANDING_SHOW + '\n[landing]\ndelay = 2\n': r"landing\.delay: only applies to style",
        LANDING_SHOW + '\n[landing]\nstyle = "spiral"\n': r"landing\.style: expected one of",
        LANDING_SHOW.replace("hold = 4", 'hold = 4\ntransition = { delay_per_drone = 1 }'):
            r"formation\[1\]\.transition\.delay_per_drone: only applies to style = \"staggered\"",
        LANDING_SHOW.replace("hold = 4", 'hold = 4\ntransition = { style = "staggered", order = "left" }'):
            r"formation\[1\]\.transition\.order: expected one of 'inner_first'",
        LANDING_SHOW.replace("hold = 4", 'hold = 4\ntransition = { assignment = "same" }'):
            r"formation\[1\]\.transition\.assignment: expected one of 'optimal', 'keep'",
    }
    for k, (body, pattern) in enumerate(bad.items()):
        with pytest.raises(ShowSourceError, match=pattern):
            parse_show(write_show(body, name=f"bad{k}.toml", drones=9, rows=3, cols=3))


def _head_on(tmp_path, spread: str):
    """A head-on swap on one line (no stagger can clear it): only a layer detour can."""
    from choreography.compile import StageTimes, _Context, _transition

    text = show_text('[[formation]]\nname = "x"\nat = 30\n'
                     'shape = { kind = "line", count = 2, length = 2.0, center = [0, 0, 3.0] }\n',
                     drones=2, rows=1, cols=2).replace("min_altitude = 2.5", f"min_altitude = 2.5\n{spread}")
    path = tmp_path / "spread.toml"
    path.write_text(text)
    src = parse_show(path)
    ctx = _Context(src, 2, [], [], [], StageTimes())
    start = np.array([[-3.0, 0.0, 20.0], [3.0, 0.0, 20.0]])
    t_min = plan_progress(start[::-1] - start, src.vehicle).duration_s
    _transition(ctx, "formation[1] 'x': transition", start, start[::-1].copy(), np.zeros((0, 3)), 100.0,
                3 * t_min, free=False)
    return ctx


def test_detours_stay_inside_the_spread_and_are_listed(tmp_path):
    ctx = _head_on(tmp_path, "")
    note = next(n for n in ctx.notes if "detoured" in n)
    far = float(re.search(r"beyond their own paths' span by up to ([\d.]+) m", note).group(1))
    assert 0 < far <= 15.0 and "safety.detour_spread = 15 m" in note
    assert re.search(r": [12] \([\d.]+ m\)", note)                 # which drones, how far
    for ph in ctx.phases:                                          # and nobody goes farther
        for end in (ph.start, ph.start + ph.delta):
            assert np.all(np.abs(end[:, 2] - 20.0) <= far + 1e-9)


def test_a_detour_beyond_the_spread_is_refused_with_the_spread_it_needs(tmp_path):
    with pytest.raises(SeparationError) as exc:
        _head_on(tmp_path, "detour_spread = 0.5")
    msg = str(exc.value)
    assert "beyond safety.detour_spread = 0.5 m: raise it to" in msg
    needed = float(re.search(r"raise it to ([\d.]+)", msg).group(1))
    ctx = _head_on(tmp_path, f"detour_spread = {needed}")
    assert any("detoured" in n for n in ctx.notes)


ALL = """\
[show]
name = "designed transitions"
drones = 9
origin = { lat = 1.2793553, lon = 103.8622635, amsl = 5.0 }

[geofence]
performance = [80, 80, 60]
soft = [100, 100, 70]
hard = [150, 150, 80]

[takeoff]
altitude = 10
home = { kind = "grid", rows = 3, cols = 3, spacing = 3.0, center = [0, -20, 0] }

[[formation]]
name = "wall"
at = 25
hold = 3
shape = { kind = "grid", rows = 3, cols = 3, spacing = 3, center = [-6, 0, 14], plane = "xz" }
transition = { style = "staggered", order = "bottom_first", delay_per_drone = 1.0 }

[[formation]]
name = "pass"
at = 35
shape = { kind = "grid", rows = 3, cols = 3, spacing = 3, center = [0, 0, 16], plane = "xz" }
transition = { assignment = "keep" }

[[formation]]
name = "ring"
at = 45
hold = 4
shape = { kind = "circle", radius = 6, center = [6, 0, 18], plane = "xz" }

[landing]
at = 52
style = "rings"
delay = 1.5
"""


def test_cli_compiles_a_show_using_all_of_these(tmp_path):
    src = tmp_path / "all.toml"
    src.write_text(ALL)
    out = tmp_path / "all.nshow"
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "compile", str(src), "-o", str(out)],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode == 0, res.stderr
    assert out.exists() and "validation: PASSED" in res.stdout
    assert "staggered bottom_first" in res.stdout
    assert "'pass': flown through at up to" in res.stdout
    assert "landing: rings descent" in res.stdout
    # The file alone re-proves the show and its contingency plan (fly-through, stagger and rings included).
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "validate", str(out)],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr


def test_the_documented_example_compiles(tmp_path):
    doc = (ROOT / "docs" / "show-format.md").read_text()
    block = doc.split("<!-- example: designed transitions -->", 1)[1].split("```toml\n", 1)[1].split("```", 1)[0]
    src = tmp_path / "doc.toml"
    src.write_text(block)
    show = compile_show(parse_show(src))
    assert show.validation.passed
    notes = " ".join(show.validation.notes)
    assert "staggered" in notes and "flown through" in notes and "descent" in notes


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-20, 20), min_size=3, max_size=3), st.lists(st.floats(-5, 5), min_size=3, max_size=3),
       st.lists(st.floats(-20, 20), min_size=3, max_size=3), st.lists(st.floats(-5, 5), min_size=3, max_size=3),
       st.floats(0.5, 30.0))
def test_hermite5_meets_both_end_states(p0, v0, p1, v1, dur):
    p0, v0, p1, v1 = (np.array([x]) for x in (p0, v0, p1, v1))
    c = hermite5(p0, v0, p1, v1, dur)
    from scipy.interpolate import PPoly

    for ax in range(3):
        pp = PPoly(c[:, :, ax], [0.0, dur])
        assert pp(0.0) == pytest.approx(p0[0, ax], abs=1e-9) and pp(dur) == pytest.approx(p1[0, ax], abs=1e-7)
        assert pp.derivative()(0.0) == pytest.approx(v0[0, ax], abs=1e-9)
        assert pp.derivative()(dur) == pytest.approx(v1[0, ax], abs=1e-7)
        assert pp.derivative(2)(0.0) == pytest.approx(0.0, abs=1e-9)
        assert pp.derivative(2)(dur) == pytest.approx(0.0, abs=1e-6)


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 12), st.floats(0.0, 3.0), st.integers(0, 2 ** 31 - 1))
@example(2, 5e-10, 0)         # a delay below the 1e-9 s that merges breaks: the drone's end was extrapolated
@example(3, 5e-10, 1)         # delays 0, 5e-10, 1e-9: a run of breaks each within 1e-9 of the one before
def test_staggered_pieces_are_the_staggered_motion(n, delay, seed):
    rng = np.random.default_rng(seed)
    start = rng.uniform(-10, 10, (n, 3))
    delta = rng.uniform(-10, 10, (n, 3))
    prog = plan_progress(delta, LIMITS)
    delays = departure_groups(rng.integers(0, 4, n).astype(float)) * delay
    t0, t1 = 7.0, 7.0 + prog.duration_s + float(delays.max()) + 1.0
    breaks, coeffs = staggered_pieces(start, delta, prog, t0, t1, delays)
    assert breaks[0] == t0 and breaks[-1] == t1 and np.all(np.diff(breaks) > 0)
    from choreography.compile import _eval_pieces

    t = np.sort(np.r_[rng.uniform(t0, t1, 50), breaks])
    got = _eval_pieces(breaks, coeffs, t)
    want = np.stack([staggered_positions(start, delta, prog, t0, delays, tt) for tt in t])
    assert np.allclose(got, want, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 10), st.integers(0, 2 ** 31 - 1))
def test_keep_assignment_fills_every_slot_and_keeps_held_ones(n_slots, seed):
    rng = np.random.default_rng(seed)
    n = 10
    start = rng.uniform(-10, 10, (n, 3))
    park = rng.uniform(-10, 10, (n, 3))
    cand = np.vstack([rng.uniform(-10, 10, (n_slots, 3)), park[: n - n_slots + 3]])
    previous = rng.permutation(n) - rng.integers(0, 2, n) * 100   # some drones were parked (negative)
    previous = np.where(previous < 0, -1, previous)
    cols = keep_assignment(start, cand, n_slots, previous)
    assert len(set(cols.tolist())) == n                         # nobody shares a candidate
    assert set(range(n_slots)) <= set(cols.tolist())            # every slot filled
    held = (previous >= 0) & (previous < n_slots)
    assert np.array_equal(cols[held], previous[held])


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 9), st.integers(0, 2 ** 31 - 1), st.floats(0.5, 6.0))
def test_leg_pairs_within_finds_every_pair_whose_segments_come_close(n, seed, dist):
    from choreography.transitions import leg_pairs_within

    rng = np.random.default_rng(seed)
    start = rng.uniform(-8, 8, (n, 3))
    delta = rng.uniform(-8, 8, (n, 3)) * rng.integers(0, 2, (n, 1))    # some drones stay still
    found = {tuple(p) for p in leg_pairs_within(start, delta, dist).tolist()}
    s = np.linspace(0.0, 1.0, 401)
    for i in range(n):
        for j in range(i + 1, n):
            a = start[i] + s[:, None] * delta[i]
            b = start[j] + s[:, None] * delta[j]
            sampled = np.linalg.norm(a[:, None] - b[None], axis=-1).min()
            if sampled < dist - 1e-6 * 0 - 0.05:
                assert (i, j) in found                   # a pair clearly within reach is never missed
            if (i, j) in found:
                assert sampled < dist + 0.1              # and a pair found really comes that close


@settings(max_examples=15, deadline=None)
@given(st.integers(2, 6), st.integers(0, 2 ** 31 - 1), st.floats(0.0, 4.0))
def test_staggered_proof_agrees_with_dense_sampling(n, seed, delay):
    from choreography.separation import check_staggered_lines
    from choreography.transitions import leg_pairs_within

    rng = np.random.default_rng(seed)
    start = rng.uniform(-6, 6, (n, 3))
    delta = rng.uniform(-8, 8, (n, 3))
    prog = plan_progress(delta, LIMITS)
    delays = rng.integers(0, 3, n) * delay
    t0, t1 = 0.0, prog.duration_s + float(delays.max())
    pairs = leg_pairs_within(start, delta, 1.5)
    check = check_staggered_lines(start, delta, prog.evaluate, prog.duration_s, prog.s_dot_max, t0, t1, delays,
                                  pairs, 1.5)
    t = np.linspace(t0, t1, 1201)
    p = np.stack([staggered_positions(start, delta, prog, t0, delays, tt) for tt in t])
    i, j = np.triu_indices(n, 1)
    dense = np.linalg.norm(p[:, i] - p[:, j], axis=-1).min()
    if not check.violations:
        assert dense >= 1.5 - 1e-9                      # proven clear is clear
    if dense < 1.5 - 1e-3:
        assert check.violations                         # a real conflict is found


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(0.0, 1e-8) | st.floats(0.0, 10.0), min_size=1, max_size=30))
def test_merged_breaks_stand_for_every_candidate_within_the_merge_tolerance(values):
    from choreography.transitions import BREAK_MERGE_S, merged_breaks

    cand = np.sort(np.array(values))
    kept = merged_breaks(cand)
    assert kept[0] == cand[0] and np.all(np.diff(kept) > BREAK_MERGE_S)
    # Each candidate is at most the tolerance after the last kept break at or before it.
    owner = kept[np.searchsorted(kept, cand, side="right") - 1]
    assert np.all(cand - owner <= BREAK_MERGE_S)
