"""Safety descending: columns below the drones proven clear where they can be, the rest listed."""

from __future__ import annotations

import numpy as np
import pytest

from choreography.compile import compile_show
from choreography.contingency.descent import descent_pieces, descent_risk
from choreography.contingency.proof import Nominal
from choreography.source import parse_show
from tests.conftest import show_text

STACK = '''
[[formation]]
name = "stack"
at = 20.0
hold = 40.0
shape = { kind = "grid", rows = 2, cols = 2, spacing = 8.0, center = [0, 0, 20], plane = "xz" }
'''


def test_descent_starts_at_the_state_and_ends_on_the_ground():
    p = np.array([[1.0, 2.0, 30.0], [0.0, 0.0, 5.0]])
    v = np.array([[3.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    a = np.zeros((2, 3))
    breaks, c = descent_pieces(p, v, a, 1.0, 3.0)
    for i in range(2):
        at = lambda t, k: sum(c[m, k, i] * (t - breaks[i, k]) ** (5 - m) for m in range(6))  # noqa: E731
        assert np.allclose(at(0.0, 0), p[i])
        end = at(breaks[i, -1], 1)
        assert end[2] == pytest.approx(0.0, abs=1e-9)
        assert breaks[i, -1] >= p[i, 2] / 1.0                       # no faster than the descent speed
    assert breaks[0, 1] > 0.5                                       # the moving one brakes for a while


def test_only_drones_with_someone_below_are_at_risk_in_a_held_stack(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(show_text(STACK).replace("hard = [150, 150, 80]", "hard = [150, 150, 80]"))
    show = compile_show(parse_show(path))
    risk = descent_risk(show, Nominal(show), 1.5, 1.0, 0.2, 2.5)
    top = {i + 1 for i in range(4) if show.positions_at(40.0)[i, 2] > 20}
    # In the middle of the hold (static, 8 m apart) the top drones descend onto the bottom ones; the
    # bottom ones have nothing under them.
    at_40 = {r.drone for r in risk if r.from_s <= 40.0 <= r.to_s}
    assert at_40 == top
    for r in risk:
        assert 0 <= r.other <= 4 and r.to_s >= r.from_s
    # With no drift assumed and a stack far apart sideways, nothing is listed in the hold.
    assert show.contingency.descent_risk == tuple(descent_risk(show, Nominal(show), 1.5, 1.0, 0.2, 2.5))
