"""The compiler on realistic shows: flyable, collision-free, exact at keyframes, or one clear error."""

from __future__ import annotations

import numpy as np
import pytest

from choreography.compile import StageTimes, compile_show
from choreography.errors import InfeasibleShowError, SeparationError, ShowSourceError
from choreography.formations import shape_points
from choreography.source import parse_show
from choreography.trajectories import TransitionTooShort
from tests.conftest import ROOT, SIMPLE_FORMATIONS


@pytest.fixture(scope="module")
def singapore(singapore16):
    return singapore16


def _dense(show, rate=100.0):
    t = np.arange(0.0, show.duration_s, 1.0 / rate)
    return t, np.stack([tr.evaluate(t) for tr in show.trajectories], axis=1)


def test_singapore_is_valid(singapore):
    v = singapore.validation
    assert v.passed and not v.failures
    assert singapore.n_drones == 16
    assert 290 < singapore.duration_s < 320            # the paper's five minutes, with take-off and landing
    assert v.peak_speed_xy_mps <= 6.0 + 1e-9 and v.peak_accel_mps2 <= 3.0 + 1e-9
    assert v.closest[0].distance_m >= 3.0


def test_independent_dense_separation(singapore):
    t, p = _dense(singapore)
    n = singapore.n_drones
    i, j = np.triu_indices(n, 1)
    d = np.linalg.norm(p[:, i] - p[:, j], axis=-1)
    assert d.min() >= singapore.min_separation_m - 1e-9
    # The compiler's closest encounter is the true minimum (dense sampling can only be above it).
    assert d.min() >= singapore.validation.closest[0].distance_m - 1e-9
    assert d.min() <= singapore.validation.closest[0].distance_m + 0.05


def test_formations_are_reached_exactly_on_time(singapore):
    src = parse_show(ROOT / "shows" / "singapore16.toml")
    for f in src.formations:
        slots = shape_points(f.shape)
        # Held still, a half-turn of a circle, a fountain and a closed path all end on the slots too.
        returns = f.motion is None or f.motion.kind in ("rotate", "fountain", "path")
        for t in (f.at_s, f.at_s + f.hold_s) if returns else (f.at_s,):
            pos = singapore.positions_at(t)
            # Each slot is occupied by exactly one drone, to numerical precision.
            d = np.linalg.norm(pos[:, None] - slots[None], axis=-1)
            assert np.allclose(d.min(axis=0), 0.0, atol=1e-9)


def test_c2_continuity_at_every_break(singapore):
    for tr in singapore.trajectories:
        inner = tr.breaks[1:-1]
        pp = tr.ppoly()
        for k in range(3):
            d = pp.derivative(k) if k else pp
            left = d(inner - 1e-9)
            right = d(inner + 1e-9)
            assert np.allclose(left, right, atol=1e-6 * (10 ** k)), k


def test_takeoff_and_landing_on_own_pad(singapore):
    seg = singapore.segments
    for i, tr in enumerate(singapore.trajectories):
        assert np.allclose(tr.evaluate(0.0), singapore.home[i], atol=1e-12)
        assert np.allclose(tr.evaluate(seg.end_s), singapore.home[i], atol=1e-9)
        above = tr.evaluate(seg.takeoff_end_s)
        assert np.allclose(above, singapore.home[i] + [0, 0, singapore.takeoff_altitude_m], atol=1e-9)


def test_lights_follow_formations(singapore):
    red = np.array([255, 32, 0])
    for lt in singapore.lights:
        assert np.allclose(lt.evaluate(5.0), 0)                       # dark during take-off
        assert np.allclose(lt.evaluate(45.0), red)                    # ferris wheel colour
        assert np.allclose(lt.evaluate(singapore.segments.end_s), 0)  # dark after landing


def test_grid100_compiles_with_detours(monkeypatch):
    # The detours and the checks are the show's own. Its contingency plan takes minutes of CPU at 100 drones;
    # the plan is proven in tests/choreography/contingency on the bundled show and on tight walls and rings.
    import choreography.compile as compiler

    monkeypatch.setattr(compiler, "_contingency", lambda src, show, report: None)
    show = compile_show(parse_show(ROOT / "shows" / "grid100.toml"))
    assert show.validation.passed and show.n_drones == 100
    assert any("layer" in n for n in show.validation.notes)


def test_infeasible_timing_names_formation_and_minimum(write_show):
    path = write_show(SIMPLE_FORMATIONS.replace("at = 35.0", "at = 26.0"))
    with pytest.raises(TransitionTooShort) as exc:
        compile_show(parse_show(path))
    msg = str(exc.value)
    assert "formation[2].at" in msg and "'line'" in msg and "needs at least" in msg and "set at >=" in msg
    earliest = float(msg.rsplit("set at >= ", 1)[1])
    fixed = write_show(SIMPLE_FORMATIONS.replace("at = 35.0", f"at = {earliest}"), name="fixed.toml")
    compile_show(parse_show(fixed))   # the suggested time is enough


def test_first_formation_too_early_after_takeoff(write_show):
    path = write_show(SIMPLE_FORMATIONS.replace("at = 20.0", "at = 5.0"))
    with pytest.raises(TransitionTooShort, match=r"formation\[1\]\.at: .*transition from take-off"):
        compile_show(parse_show(path))


def test_formation_too_dense_names_the_points(write_show):
    path = write_show('[[formation]]\nname = "tight"\nat = 30\n'
                      'shape = { kind = "circle", radius = 0.5, center = [0, 0, 15] }\n')
    with pytest.raises(ShowSourceError, match=r"show.toml:\d+: formation\[1\]\.shape: formation\[1\] 'tight': "
                                              r"points \d+ .* and \d+ .* are 0\.71 m apart"):
        compile_show(parse_show(path))


def test_more_points_than_drones(write_show):
    path = write_show('[[formation]]\nname = "big"\nat = 30\n'
                      'shape = { kind = "circle", count = 9, radius = 8, center = [0, 0, 15] }\n')
    with pytest.raises(ShowSourceError, match="has 9 points but the show has only 4 drones"):
        compile_show(parse_show(path))


def test_formation_outside_the_zone_or_too_low(write_show):
    path = write_show('[[formation]]\nname = "far"\nat = 30\nshape = { kind = "line", length = 6, center = [39, 0, 15] }\n')
    with pytest.raises(ShowSourceError, match="outside the performance zone"):
        compile_show(parse_show(path))
    path = write_show('[[formation]]\nname = "low"\nat = 30\nshape = { kind = "line", length = 6, center = [0, 0, 1] }\n',
                      name="low.toml")
    with pytest.raises(ShowSourceError, match="below safety.min_altitude"):
        compile_show(parse_show(path))


def test_spare_drones_park_dark(write_show):
    path = write_show('[[formation]]\nname = "pair"\nat = 30\nhold = 5\n'
                      'shape = { kind = "line", count = 2, length = 6, center = [0, 0, 20] }\n'
                      'lights = { color = "white" }\n')
    show = compile_show(parse_show(path))
    assert show.formations[0].n_parked == 2
    colours = np.array([lt.evaluate(32.0) for lt in show.lights])
    assert (colours.sum(axis=1) > 0).sum() == 2
    assert any("parked" in n for n in show.validation.notes)
    lit = colours.sum(axis=1) > 0
    pos = show.positions_at(32.0)
    assert np.allclose(np.sort(pos[lit][:, 0]), [-3, 3])


def test_crossing_is_resolved_by_a_detour(write_show):
    # Two drones must swap ends of a line they share with their pads' order fixed: landing forces it.
    formations = ('[[formation]]\nname = "swap"\nat = 30\nhold = 2\n'
                  'shape = { kind = "points", center = [0, 0, 10], points = [[-3, -20, 0], [3, -20, 0], '
                  '[-3, -17, 0], [3, -17, 0]] }\n')
    show = compile_show(parse_show(write_show(formations)))
    assert show.validation.passed


def test_unresolvable_conflict_names_drones_time_distance(tmp_path):
    """A fixed head-on swap in a zone with no room for layers on any axis must fail, naming everything."""
    from choreography.compile import StageTimes, _Context, _transition
    from tests.conftest import show_text

    text = show_text('[[formation]]\nname = "x"\nat = 30\n'
                     'shape = { kind = "line", count = 2, length = 2.0, center = [0, 0, 3.0] }\n',
                     drones=2, rows=1, cols=2)
    text = (text.replace("performance = [80, 80, 60]", "performance = [8, 2.05, 3.2]")
            .replace("spacing = 3.0, center = [0, -20, 0]", "spacing = 2.0, center = [0, 0, 0]")
            .replace("min_separation = 1.5", "min_separation = 2.0")
            .replace("altitude = 10", "altitude = 3").replace("min_altitude = 2.5", "min_altitude = 2.9"))
    path = tmp_path / "tight.toml"
    path.write_text(text)
    src = parse_show(path)
    ctx = _Context(src, 2, [], [], [], StageTimes())
    start = np.array([[-3.0, 0.0, 3.0], [3.0, 0.0, 3.0]])
    with pytest.raises(SeparationError) as exc:
        _transition(ctx, "landing: return over the pads", start, start[::-1].copy(), np.zeros((0, 3)),
                    100.0, None, free=False)
    msg = str(exc.value)
    assert "tight.toml: landing: return over the pads: drones 1 and 2 come within 0.00 m at t=" in msg
    t = float(msg.split("t=")[1].split(" s")[0])
    assert t > 100.0
    assert "neither re-assignment, staggered departures nor a layer detour clears it" in msg


def test_endurance_is_a_hard_check(write_show):
    path = write_show(SIMPLE_FORMATIONS)
    path.write_text(path.read_text().replace("endurance = 1500", "endurance = 30"))
    with pytest.raises(InfeasibleShowError, match="exceeds vehicle.endurance = 30 s"):
        compile_show(parse_show(path))


def test_stage_times_are_reported(write_show):
    times = StageTimes()
    compile_show(parse_show(write_show(SIMPLE_FORMATIONS)), times=times)
    assert {"shapes", "assignment", "trajectories", "separation", "validation"} <= set(times.seconds)
