"""Passing priorities and the one-step-late exchange of predicted trajectories."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from onboard.nmpc.exchange import constant_velocity_prediction, gives_way, passing_rank, shifted_prediction


@given(st.lists(st.booleans(), min_size=1, max_size=30), st.randoms(use_true_random=False))
def test_rank_puts_drones_off_their_plan_first_then_the_show_order(off, rnd):
    numbers = np.array(rnd.sample(range(1, 300), len(off)))
    off = np.array(off)
    rank = passing_rank(off, numbers)
    assert len(set(rank.tolist())) == len(off)                     # a strict hierarchy
    order = np.argsort(-rank)                                      # right of way first
    keys = [(not off[i], numbers[i]) for i in order]
    assert keys == sorted(keys)


@given(st.lists(st.integers(-1000, 1000), min_size=1, max_size=20, unique=True))
def test_gives_way_is_a_strict_order(rank):
    w = gives_way(np.array(rank))
    assert not w.diagonal().any()
    assert not (w & w.T).any()                                     # never both ways
    assert ((w | w.T) | np.eye(len(rank), dtype=bool)).all()       # every pair decided
    top = int(np.argmax(rank))
    assert not w[top].any()                                        # the highest gives way to nobody


def test_the_paper_pair_uav_2_first():
    w = gives_way(np.array([0, 1]))
    assert w[0, 1] and not w[1, 0]


def test_shifted_prediction_is_the_previous_plan_one_step_on():
    dt = 0.1
    n = 5
    x = np.zeros((n + 1, 8))
    x[:, 0] = np.arange(n + 1) * 0.3           # made at t - dt: positions at t - dt, t, ..., t + (n-1) dt
    x[:, 3] = 3.0
    q = shifted_prediction(x, dt)
    assert q.shape == (n, 3)
    assert np.allclose(q[:-1, 0], x[2:, 0])   # t + dt .. t + (n-1) dt
    assert np.isclose(q[-1, 0], x[-1, 0] + dt * 3.0)
    moved = x.copy()
    moved[:, 0:3] += 1.0
    batch = shifted_prediction(np.stack([x, moved]), dt)       # several UAVs at once
    assert batch.shape == (2, n, 3) and np.allclose(batch[1], q + 1.0)


def test_constant_velocity_prediction():
    x = np.array([1.0, 2.0, 3.0, 0.5, -1.0, 0.0, 0.1, 0.2])
    q = constant_velocity_prediction(x, 4, 0.1)
    assert q.shape == (4, 3)
    assert np.allclose(q[-1], [1.2, 1.6, 3.0])
