"""Errors that say the fix: static checks first and all together, sizes, holds, fences and tolerances that work."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from choreography import compile as comp
from choreography.errors import InfeasibleShowError, SeparationError, ShowSourceError, ShowSourceErrors
from choreography.separation import SEPARATION_TOLERANCE_M, check_lines, check_static
from choreography.source import parse_show
from tests.conftest import SIMPLE_FORMATIONS


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


@settings(max_examples=100, deadline=None)
@given(d=st.floats(0.1, 20.0), direction=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1),
       origin=st.tuples(*[st.floats(-50, 50)] * 3))
def test_an_exact_gap_of_min_separation_passes_and_a_closer_one_fails(d, direction, origin):
    """A pair placed exactly min_separation apart (up to rounding) is clear; 10 micrometres closer is not."""
    a = np.asarray(origin)
    exact = np.stack([a, a + d * _unit(direction)])
    closer = np.stack([a, a + (d - 1e-5) * _unit(direction)])
    assert check_static(exact, d, 0.0).violations == ()
    assert check_static(closer, d, 0.0).violations != ()
    still = np.zeros_like(exact)
    assert check_lines(exact, still, d, lambda s: s).violations == ()
    assert check_lines(closer, still, d, lambda s: s).violations != ()
    assert SEPARATION_TOLERANCE_M == 1e-6


def test_a_grid_spaced_exactly_at_min_separation_compiles(write_show):
    body = SIMPLE_FORMATIONS.replace("spacing = 4.0", "spacing = 0.8").replace("length = 12.0", "length = 2.4")
    path = write_show(body)
    path.write_text(path.read_text().replace("min_separation = 1.5", "min_separation = 0.8"))
    src = parse_show(path)
    pads, slots = comp._static_checks(src, False)
    assert len(slots) == 2
    # 2.4 m / 3 gaps is 0.8 m up to rounding: exactly at the minimum, accepted.
    assert min(np.linalg.norm(np.diff(slots[1], axis=0), axis=1)) == pytest.approx(0.8, abs=1e-12)


def test_a_crowded_shape_gives_the_size_that_works(write_show):
    path = write_show('[[formation]]\nname = "ring"\nat = 30\n'
                      'shape = { kind = "circle", radius = 0.9, center = [0, 0, 15] }\n')
    with pytest.raises(ShowSourceError) as exc:
        comp._static_checks(parse_show(path), False)
    msg = str(exc.value)
    assert re.search(r"formation\[1\]\.shape: formation\[1\] 'ring': points 1 .* and 2 .* apart", msg), msg
    radius = float(re.search(r"set formation\[1\]\.shape\.radius >= ([\d.]+) m", msg).group(1))
    assert radius > 0.9
    fixed = path.parent / "fixed.toml"
    fixed.write_text(path.read_text().replace("radius = 0.9", f"radius = {radius}"))
    comp._static_checks(parse_show(fixed), False)                     # the suggested size passes
    smaller = path.parent / "smaller.toml"
    smaller.write_text(path.read_text().replace("radius = 0.9", f"radius = {radius - 0.1:.1f}"))
    with pytest.raises(ShowSourceError):
        comp._static_checks(parse_show(smaller), False)              # and it is the least tenth that does


STAR = """\
[[formation]]
name = "star"
at = 40
shape = { kind = "star", points = 5, outer = OUTER, inner = INNER, count = COUNT, center = [0, 0, 30], plane = "xz" }
"""


def test_a_crowded_star_names_the_size_that_fits_its_count_and_the_count_that_fits_its_size(write_show):
    def star(outer, inner, count, name="show.toml"):
        text = STAR.replace("OUTER", str(outer)).replace("INNER", str(inner)).replace("COUNT", str(count))
        return write_show(text, name=name, drones=49, rows=7, cols=7)

    path = star(8.0, 3.2, 49)
    with pytest.raises(ShowSourceError) as exc:
        comp._static_checks(parse_show(path), False)
    msg = str(exc.value)
    line = next(i for i, t in enumerate(path.read_text().splitlines(), 1) if t.startswith("shape = "))
    assert msg.startswith(f"{path}:{line}: formation[1].shape: formation[1] 'star': points "), msg
    assert len(msg.splitlines()) == 1
    m = re.search(r"; set formation\[1\]\.shape\.outer >= ([\d.]+) m and formation\[1\]\.shape\.inner >= "
                  r"([\d.]+) m \(scaled together\), or formation\[1\]\.shape\.count <= (\d+) \(the rest parked\)$", msg)
    assert m, msg
    outer, inner, count = float(m.group(1)), float(m.group(2)), int(m.group(3))
    assert outer > 8.0 and inner > 3.2 and 1 <= count < 49
    comp._static_checks(parse_show(star(outer, inner, 49, "bigger.toml")), False)        # the size fits 49
    comp._static_checks(parse_show(star(8.0, 3.2, count, "fewer.toml")), False)         # the count fits the size
    with pytest.raises(ShowSourceError):
        comp._static_checks(parse_show(star(8.0, 3.2, count + 1, "one_more.toml")), False)


def test_the_default_fences_pass_the_margin_check_and_a_fast_breach_gives_both_fixes(write_show):
    path = write_show(SIMPLE_FORMATIONS)
    text = path.read_text().replace("hard = [150, 150, 80]", "hard = [120, 120, 80]")
    path.write_text(text)
    assert comp._margin_failures(parse_show(path)) == []
    path.write_text(text + "\n[environment]\nbreach_speed = 6.0\n")
    (fail,) = comp._margin_failures(parse_show(path))
    assert fail.startswith("geofence.hard: ") and "drifts 21.7 m" in fail
    hard = re.search(r"geofence\.hard = (\[[\d, ]+\])", fail).group(1)
    breach = float(re.search(r"environment\.breach_speed <= ([\d.]+)", fail).group(1))
    path.write_text(text.replace("hard = [120, 120, 80]", f"hard = {hard}") + "\n[environment]\nbreach_speed = 6.0\n")
    assert comp._margin_failures(parse_show(path)) == []
    path.write_text(text + f"\n[environment]\nbreach_speed = {breach}\n")
    assert comp._margin_failures(parse_show(path)) == []
    path.write_text(text + f"\n[environment]\nbreach_speed = {breach + 0.05:.2f}\n")
    assert comp._margin_failures(parse_show(path)) != []


CROWDED_AND_FAST = """\
[[formation]]
name = "dense"
at = 20
shape = { kind = "circle", radius = 0.5, center = [0, 0, 15] }

[[formation]]
name = "fountain"
at = 40
hold = 2
shape = { kind = "grid", rows = 2, cols = 2, spacing = 4.0, center = [0, 0, 15] }
motion = { kind = "fountain", height = 8, cycles = 2 }
"""
"""A crowded circle, then a fountain too fast for the vehicle limits: two static errors."""

BAD_STATIC = CROWDED_AND_FAST + """
[[formation]]
name = "low"
at = 60
shape = { kind = "line", length = 9, center = [0, 0, 1] }
"""


def test_every_static_error_comes_together_before_any_transition(write_show, monkeypatch):
    path = write_show(BAD_STATIC)
    path.write_text(path.read_text() + "\n[environment]\nbreach_speed = 20.0\n")
    planned = []
    monkeypatch.setattr(comp, "_transition", lambda *a, **k: planned.append(a) or pytest.fail("planned"))
    with pytest.raises(ShowSourceErrors) as exc:
        comp.compile_show(parse_show(path))
    lines = str(exc.value).splitlines()
    assert len(lines) == 4, lines
    assert "formation[1].shape: formation[1] 'dense': points" in lines[0]
    assert "formation[2].motion: formation[2] 'fountain': fountain: a fountain period of 1.00 s is too fast" in lines[1]
    need = float(re.search(r"with period unset \(it fills the hold\), set formation\[2\]\.hold >= ([\d.]+)$",
                           lines[1]).group(1))
    from choreography.motions import fountain_min_period

    assert need == pytest.approx(2 * fountain_min_period(8, 0, parse_show(path).vehicle), abs=0.01)
    path.write_text(path.read_text().replace("hold = 2\n", f"hold = {need}\n").replace("at = 60", "at = 80"))
    with pytest.raises(ShowSourceErrors) as exc:
        comp.compile_show(parse_show(path))
    assert len(str(exc.value).splitlines()) == 3 and "fountain" not in str(exc.value)   # the hold given works
    assert "formation[3].shape: formation[3] 'low': point 1 " in lines[2] and "center z >= " in lines[2]
    assert "geofence.hard: a drone breaching the soft fence at 20 m/s" in lines[3]
    assert all(re.match(rf"{re.escape(str(path))}:\d+: ", t) for t in lines), lines
    assert planned == []


WHEEL = """\
[[formation]]
name = "wheel"
at = 25
hold = HOLD
shape = { kind = "circle", radius = 10.0, center = [0, 0, 20] }
motion = { kind = "rotate", axis = "y", turns = 1 }

[[formation]]
name = "line"
at = NEXT
shape = { kind = "line", length = 12, center = [0, 0, 15] }
"""


def test_a_limit_excess_names_the_formation_its_line_and_a_hold_that_works(write_show, monkeypatch):
    # The rotate's own minimum hold keeps climb and descent (test_motions); planned here on rates twice
    # too fast, so that the excess is found where every limit is measured, on the compiled show.
    import choreography.motions as motions

    real = motions.polar_rate_limits
    monkeypatch.setattr(motions, "polar_rate_limits", lambda *a, **kw: tuple(2.0 * x for x in real(*a, **kw)))
    path = write_show(WHEEL.replace("HOLD", "19.3").replace("NEXT", "60"))
    with pytest.raises(InfeasibleShowError) as exc:
        comp.compile_show(parse_show(path))
    lines = str(exc.value).splitlines()
    line = path.read_text().splitlines().index("hold = 19.3") + 1
    first = lines[0]
    assert first.startswith(f"{path}:{line}: formation[1].hold: drone ")
    assert "exceeds the limit" in first and "during the rotate of formation[1] 'wheel' (25.00-44.30 s)" in first
    m = re.search(r"set formation\[1\]\.hold >= ([\d.]+) \(and formation\[2\]\.at >= ([\d.]+), keeping its "
                  r"transition\), or vehicle\.max_speed_(up|down) >= [\d.]+$", first)
    assert m, first
    hold, nxt = m.group(1), m.group(2)
    fixed = write_show(WHEEL.replace("HOLD", hold).replace("NEXT", nxt), name="fixed.toml")
    show = comp.compile_show(parse_show(fixed))
    assert show.validation.passed


def test_a_landing_conflict_names_the_keys_that_set_the_landing(write_show, monkeypatch):
    real = comp._transition

    def transition(ctx, what, *args, **kw):
        if what.startswith("landing"):
            raise SeparationError(f"{ctx.src.path}: {what}: drones 1 and 2 come within 0.40 m at t=50.00 s")
        return real(ctx, what, *args, **kw)

    monkeypatch.setattr(comp, "_transition", transition)
    monkeypatch.setattr(comp, "_contingency", lambda *a: None)
    path = write_show(SIMPLE_FORMATIONS)
    with pytest.raises(SeparationError) as exc:
        comp.compile_show(parse_show(path))
    msg = str(exc.value)
    assert "more time" not in msg
    line = path.read_text().splitlines().index('name = "line"')   # the [[formation]] header above it
    assert msg.startswith(f"{path}:{line}: formation[2]: landing: return over the pads: drones 1 and 2")
    assert "[landing].at only sets when it starts" in msg and "formation[2] 'line'" in msg and "takeoff.home" in msg


ONE_ROUND = CROWDED_AND_FAST + """
[[formation]]
name = "typo"
at = 60
hodl = 5
shape = { kind = "line", length = 9, center = [0, 0, 20] }
"""


def test_a_typo_a_fast_fountain_and_a_crowded_shape_are_reported_in_one_round(write_show, tmp_path, capsys,
                                                                              monkeypatch):
    from choreography.cli import main

    path = write_show(ONE_ROUND)
    path.write_text(path.read_text().replace("altitude = 10\n", "altitdue = 10\n"))   # a typo in [takeoff] too
    monkeypatch.setattr(comp, "_transition", lambda *a, **k: pytest.fail("a transition was planned"))
    out = tmp_path / "x.nshow"
    assert main(["compile", str(path), "-o", str(out)]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert not out.exists()
    text = path.read_text().splitlines()
    at = {key: next(i for i, t in enumerate(text, 1) if t.startswith(key))
          for key in ("altitdue", "hodl", "shape", "motion")}
    expected = [
        f"{path}:{at['altitdue']}: takeoff.altitdue: unknown key; did you mean `altitude`?",
        f"{path}:{at['hodl']}: formation[3].hodl: unknown key; did you mean `hold`?",
        f"{path}:{at['shape']}: formation[1].shape: formation[1] 'dense': points ",
        f"{path}:{at['motion']}: formation[2].motion: formation[2] 'fountain': fountain: a fountain period of 1.00 s is too fast",
    ]
    got = [t.removeprefix("nightshow: error: ") for t in lines]
    assert len(got) == len(expected), got      # the missing takeoff.altitude is named as the typo, once
    for want, g in zip(expected, got):
        assert g.startswith(want), (want, g)
    assert any("set formation[1].shape.radius >= " in g for g in got)
    assert all(re.match(rf"{re.escape(str(path))}:\d+: ", g) for g in got), got


def test_static_checks_skip_what_reads_a_table_with_an_error(write_show):
    # A typo in [vehicle]: the fountain's period depends on the limits meant, so it waits; the shapes do not.
    path = write_show(BAD_STATIC)
    path.write_text(path.read_text().replace("max_accel = 3.0", "max_acel = 3.0"))
    with pytest.raises(ShowSourceErrors) as exc:
        parse_show(path)
    text = str(exc.value)
    assert "vehicle.max_acel: unknown key" in text
    assert "formation[1] 'dense': points" in text and "formation[3] 'low': point 1" in text
    assert "fountain" not in text and "geofence.hard" not in text
    # Without the reading error, the same source reads and the compiler gives the fountain's error.
    path.write_text(path.read_text().replace("max_acel = 3.0", "max_accel = 3.0"))
    with pytest.raises(ShowSourceErrors) as exc:
        comp.compile_show(parse_show(path))
    assert "fountain" in str(exc.value)
