"""The show's closest approach is named by one rule everywhere: among the pairs within CLOSEST_TIE_M of the
minimum, the lowest pair (`separation.tie_first`), so `compile` and `validate` name the same one."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import choreography.compile as compile_module
from choreography.report import _separation, analyse_show
from choreography.separation import CLOSEST_TIE_M, check_lines, check_static, tie_first
from choreography.source import parse_show
from tests.conftest import show_text


def _line(n: int, lowest_gap: float) -> np.ndarray:
    """n drones on a line 3 m apart, except the first pair, `lowest_gap` apart."""
    x = np.concatenate([[0.0], lowest_gap + 3.0 * np.arange(n - 1)])
    return np.column_stack([x, np.zeros(n), np.full(n, 10.0)])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(2.0, 2.01), st.integers(0, 20), st.integers(21, 40),
                          st.floats(0.0, 100.0)), min_size=1, max_size=30), st.randoms())
def test_tie_first_names_the_lowest_pair_within_the_tie_whatever_the_order(items, rnd):
    shuffled = list(items)
    rnd.shuffle(shuffled)
    got = tie_first(shuffled, lambda e: e)
    d0 = min(e[0] for e in items)
    tied = [e for e in items if e[0] <= d0 + CLOSEST_TIE_M]
    assert got[0][1:3] == min(e[1:3] for e in tied)
    assert sorted(got) == sorted(items)
    assert [e[0] for e in got[len(tied):]] == sorted(e[0] for e in items if e[0] > d0 + CLOSEST_TIE_M)


def test_exact_checks_keep_the_lowest_tied_pair_first_beyond_keep():
    # 30 drones: 28 pairs exactly 3 m apart, the first pair 0.5 mm further. More ties than `keep`: the first
    # pair is still the one named, on a held formation and on a straight leg alike.
    p = _line(30, 3.0005)
    held = check_static(p, 1.5, 7.0, keep=5)
    assert (held.closest[0].a, held.closest[0].b) == (0, 1)
    leg = check_lines(p, np.tile([0.0, 4.0, 2.0], (30, 1)), 1.5, lambda s: 10.0 + s, keep=5)
    assert (leg.closest[0].a, leg.closest[0].b) == (0, 1)
    assert len(leg.closest) == 5
    # Beyond the tie the nearest still comes first.
    far = check_static(_line(30, 3.01), 1.5, 7.0, keep=5)
    assert (far.closest[0].a, far.closest[0].b) != (0, 1) and far.closest[0].distance_m == 3.0


def test_validate_names_the_lowest_tied_pair_at_its_own_closest():
    p = _line(12, 3.0005)
    times = np.arange(0.0, 2.0, 0.1)
    pos = np.repeat(p[None], len(times), axis=0)
    show = SimpleNamespace(n_drones=12, limits=SimpleNamespace(max_accel_mps2=3.0), min_separation_m=1.5,
                           trajectories=())
    d, (a, b, t), _ = _separation(show, times, pos, np.zeros_like(pos), 0.1)
    assert (a, b) == (1, 2) and math.isclose(d, 3.0) and t == 0.0


def test_compile_and_validate_name_the_same_pair(tmp_path, monkeypatch):
    # Nine drones flying their pads' grid (3 m) up, over and down: twelve pairs 3 m apart the whole show.
    monkeypatch.setattr(compile_module, "_contingency", lambda src, show, report: None)
    path = tmp_path / "s.toml"
    path.write_text(show_text('''
        [[formation]]
        at = 20.0
        hold = 4.0
        shape = { kind = "grid", rows = 3, cols = 3, spacing = 3.0, center = [0, -20, 15], plane = "xy" }
        ''', drones=9, rows=3, cols=3))
    show = compile_module.compile_show(parse_show(path))
    e = show.validation.closest[0]
    rep = analyse_show(show)
    assert (e.drone_a, e.drone_b) == rep.closest_at[:2]
    assert abs(e.distance_m - rep.closest_m) < CLOSEST_TIE_M
    # And it is the lowest of the pairs that tie, by dense sampling.
    times = np.arange(show.segments.takeoff_end_s, show.segments.landing_start_s, 0.05)
    pos = np.stack([tr.evaluate(times) for tr in show.trajectories], axis=1)
    gaps = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1).min(axis=0)
    gaps[np.tril_indices(9)] = np.inf
    tied = np.argwhere(gaps <= gaps.min() + CLOSEST_TIE_M / 2)
    assert (e.drone_a, e.drone_b) == tuple(int(x) + 1 for x in min(map(tuple, tied)))
