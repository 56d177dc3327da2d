"""Validation report: each check passes on a good show and fails on one built to fail it."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicSpline

from choreography.compile import compile_show
from choreography.errors import InfeasibleShowError, ShowSourceError
from choreography.report import _refine, analyse_show, geofence_margins
from choreography.showfile import read_show
from choreography.showfile import write_show as write_nshow
from choreography.showfile.model import Trajectory
from choreography.source import parse_show
from tests.conftest import SIMPLE_FORMATIONS


def test_margins_reproduce_the_papers_numbers():
    # Paper 7.3.1: 0.5 s to confirm, 2 m/s ground speed + 4 m/s wind -> 3 m; braking at 3 m/s^2 from 6 m/s -> 6 m;
    # 6 m/s from 80 m -> the 170 x 170 x 80 m safety boundary around the 120 x 120 x 80 m hard fence.
    m = geofence_margins((100, 100, 70), (120, 120, 80), breach_speed=2.0, wind=4.0, decel=3.0, climb=2.5,
                         max_speed_xy=6.0)
    assert m.confirm_s == 0.5
    assert m.confirm_drift_m == pytest.approx(3.0)
    assert m.braking_drift_m == pytest.approx(6.0)
    assert m.soft_drift_m == pytest.approx(9.0) and m.soft_drift_m <= m.soft_to_hard_m[0] == 10.0
    assert m.termination_drift_m == pytest.approx(6.0 * math.sqrt(2 * 80 / 9.80665))
    assert m.safety_box_m == (170.0, 170.0, 80.0)


@pytest.fixture(scope="module")
def singapore(singapore16):
    return singapore16


@pytest.fixture(scope="module")
def singapore_report(singapore):
    return analyse_show(singapore)


def test_every_hard_check_passes_on_the_bundled_show(singapore_report):
    r = singapore_report
    assert r.passed, r.failures()
    names = {c.name for c in r.checks}
    assert {"separation", "horizontal speed", "climb rate", "descent rate", "acceleration", "jerk",
            "performance zone", "minimum altitude", "soft -> hard geofence margin",
            "hard -> safety boundary margin", "endurance", "contingency plan", "contingency: single return",
            "contingency: fleet return", "contingency: single landing", "contingency: fleet landing",
            "safety descending (no GPS)"} <= names


def test_separation_proof_agrees_with_the_compiler(singapore, singapore_report):
    exact = singapore.validation.closest[0].distance_m
    assert singapore_report.closest_m == pytest.approx(exact, abs=2e-3)
    assert np.nanmin(singapore_report.min_distance_m) >= singapore_report.closest_m - 1e-9


def _with_trajectory(show, i, shift):
    """A copy of the show with drone i's path moved by `shift` (m) while airborne."""
    tr = show.trajectories[i]
    c = tr.coeffs.copy()
    c[-1] = c[-1] + np.asarray(shift)
    trs = list(show.trajectories)
    trs[i] = Trajectory(tr.breaks, c)
    return dataclasses.replace(show, trajectories=tuple(trs))


def _failed(report):
    return {c.name for c in report.checks if c.hard and not c.passed}


def test_separation_fails_when_two_paths_meet(singapore):
    # Move drone 2 onto drone 1's path: the proof must find the meeting.
    d = singapore.trajectories[0].coeffs - singapore.trajectories[1].coeffs
    bad = _with_trajectory(singapore, 1, 0.0)
    trs = list(bad.trajectories)
    trs[1] = Trajectory(singapore.trajectories[1].breaks, singapore.trajectories[1].coeffs + d * 0.999)
    # Without its plan: re-proving every return route against a show that now collides costs minutes and is
    # not what this test is about (the plan's own failures are tested in tests/choreography/contingency).
    report = analyse_show(dataclasses.replace(bad, trajectories=tuple(trs), contingency=None))
    assert "separation" in _failed(report)
    assert report.closest_m < 0.1


def test_zone_and_altitude_fail_when_a_path_leaves(singapore):
    high = analyse_show(_with_trajectory(singapore, 3, [0.0, 0.0, 30.0]))
    assert "performance zone" in _failed(high)
    low = analyse_show(_with_trajectory(singapore, 3, [0.0, 0.0, -16.0]))
    assert "minimum altitude" in _failed(low)


def test_dynamics_and_endurance_fail_against_tighter_limits(singapore):
    lim = dataclasses.replace(singapore.limits, max_speed_xy_mps=5.0, max_jerk_mps3=8.0, endurance_s=200.0)
    report = analyse_show(dataclasses.replace(singapore, limits=lim))
    assert {"horizontal speed", "jerk", "endurance"} <= _failed(report)


def test_geofence_margins_fail_for_a_fast_breach(singapore):
    env = dataclasses.replace(singapore.environment, breach_speed_mps=6.0)
    report = analyse_show(dataclasses.replace(singapore, environment=env))
    assert "soft -> hard geofence margin" in _failed(report)
    small = dataclasses.replace(singapore.geofence, safety_m=(150.0, 150.0, 80.0))
    assert "hard -> safety boundary margin" in _failed(analyse_show(dataclasses.replace(singapore, geofence=small)))


def test_compile_refuses_bad_margins_unless_forced(write_show, tmp_path):
    path = write_show(SIMPLE_FORMATIONS)
    path.write_text(path.read_text().replace("hard = [150, 150, 80]", "hard = [110, 110, 80]"))
    src = parse_show(path)
    with pytest.raises(ShowSourceError, match=r"geofence\.hard: a drone breaching the soft fence"):
        compile_show(src)   # a static check: refused before any transition is planned
    forced = compile_show(src, force=True)
    assert not forced.validation.passed and forced.validation.failures
    out = tmp_path / "forced.nshow"
    write_nshow(forced, out)
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "validate", str(out)], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 1
    lines = res.stderr.strip().splitlines()
    assert lines and all(line.startswith(f"nightshow: {out}: ") for line in lines)
    assert any("soft -> hard geofence margin" in line for line in lines)
    assert any("marked invalid" in line for line in lines)
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "compile", str(path), "-o",
                          str(tmp_path / "f2.nshow"), "--force"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 1 and "marked invalid" in res.stdout and (tmp_path / "f2.nshow").exists()


def test_validate_passes_on_the_bundled_show(tmp_path, singapore):
    out = tmp_path / "s.nshow"
    write_nshow(singapore, out)
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "validate", str(out)], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "validation: PASSED" in res.stdout and "ok   separation" in res.stdout


def test_report_html_is_self_contained(tmp_path, singapore):
    out = tmp_path / "s.nshow"
    write_nshow(singapore, out)
    html_path = tmp_path / "r" / "report.html"
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "report", str(out), "-o", str(html_path)],
                         capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr
    text = html_path.read_text()
    assert text.count("data:image/png;base64,") >= 6        # separation, dynamics, space, endurance, contingency, lights
    assert "src='http" not in text and 'src="http' not in text
    for heading in ("Separation", "Dynamics", "Space", "Geofence margins", "Endurance", "Contingency plan", "Lights"):
        assert f"<h2>{heading}" in text
    # Per scenario the closest approach and where, the clearance plot, the residual risk.
    for scenario in ("single return", "fleet return", "single landing", "fleet landing"):
        assert f"<td>{scenario}</td>" in text
    assert "<h3>Safety descending without GPS: residual risk</h3>" in text
    assert "170 x 170 x 80 m" in text
    assert read_show(out).validation.passed


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 6))
def test_refine_finds_a_pairs_minimum_to_its_tolerance(seed, pieces):
    # Two random quintic paths: the branch and bound's minimum over a set of frames is a distance the pair
    # really reaches, and no dense sample of the pair comes closer by more than the tolerance.
    rng = np.random.default_rng(seed)
    knots = np.concatenate([[0.0], np.cumsum(rng.uniform(0.5, 3.0, pieces))])

    def path():                                   # C2 cubics, padded to the compiler's six coefficients
        c = CubicSpline(knots, rng.normal(0.0, 3.0, (knots.size, 3))).c
        return Trajectory(knots, np.concatenate([np.zeros((2,) + c.shape[1:]), c]))

    ta, tb = path(), path()
    breaks = ta.breaks
    t = np.linspace(breaks[0], breaks[-1], 200_001)
    sampled = np.linalg.norm(ta.evaluate(t) - tb.evaluate(t), axis=1)
    v_rel = float(np.linalg.norm(ta.evaluate(t, 1) - tb.evaluate(t, 1), axis=1).max()) * 1.01
    frames = np.linspace(breaks[0], breaks[-1], 41)
    lo, hi = frames[:-1], frames[1:]
    d, at = _refine(ta, tb, lo, hi, np.full(lo.size, v_rel), min_sep=math.inf, tol=1e-3)
    assert d == pytest.approx(float(np.linalg.norm(ta.evaluate(at) - tb.evaluate(at))), abs=1e-12)
    assert d <= sampled.min() + 1e-3
    # A known minimum to beat prunes everything that cannot beat it.
    assert _refine(ta, tb, lo, hi, np.full(lo.size, v_rel), math.inf, best=d - 0.5)[0] >= d - 0.5 - 1e-3


class _Line:
    """A duck-typed trajectory: x = |t - t_star| + offset, so a pair's distance has slope 1 everywhere."""

    def __init__(self, offset, t_star):
        self.offset, self.t_star = offset, t_star

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        return np.stack([np.abs(t - self.t_star) + self.offset, 0 * t, 0 * t], axis=-1)


def test_refine_does_not_drop_a_dip_below_the_minimum_behind_a_closest_just_above_it():
    # The fleet's closest so far is 0.2 mm above the minimum; this pair's middle sample is 0.1 mm above it
    # and its distance falls to 0.3 mm below it at the interval's end. Dropping intervals that cannot beat the
    # closest by 1 mm would pass the show; the dip must be found.
    min_sep, tol = 1.5, 1e-3
    a, b = _Line(min_sep - 3e-4, 8e-4), _Line(0.0, 10.0)
    b.evaluate = lambda t: np.zeros((np.size(t), 3))
    d, _ = _refine(a, b, np.array([0.0]), np.array([8e-4]), np.array([1.0]), min_sep, min_sep + 2e-4, tol)
    assert d < min_sep - 5e-5
