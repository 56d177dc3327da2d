"""The batch emulator's fast paths give the numbers of the plain formulas, to the last bit.

Each fast path (the fleet RK4 on preallocated rows, the fleet reference's cached piece lookup, the
inversion's in-place outputs, the repeat counts' shortcut, the body-frame rotation written out, the
closest pair without a tree) is held against the straightforward arithmetic it replaces with
`np.array_equal`: a seeded batch run must fly the same trajectories after a speed-up.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from choreography.showfile import Trajectory
from onboard.detection import count_repeats
from onboard.dynamics import FleetIntegrator, dynamics, integrate, rk4_step, rotation, world_to_body
from onboard.flown import BRUTE_FORCE_MAX, closest_airborne_pair
from onboard.params import G, AirframeSpread, VehicleParams, draw_airframes
from onboard.reference import FleetReference
from onboard.rpt import invert

VP = VehicleParams()


def _state(rng, n, cols):
    x = np.column_stack([rng.uniform(-50, 50, (n, 3)), rng.normal(0, 3, (n, 3)), rng.normal(0, 0.4, (n, 2)),
                         rng.uniform(0, 2 * G, (n, 1))])[:, :cols]
    u = np.column_stack([rng.uniform(0, 2 * G, n), rng.normal(0, 0.4, (n, 2))])
    return x, u


@given(st.integers(0, 2 ** 32 - 1), st.integers(2, 40), st.sampled_from([8, 9]), st.booleans(), st.integers(1, 4))
@settings(max_examples=60, deadline=None)
def test_fleet_integrate_is_rk4_of_dynamics_bit_for_bit(seed, n, cols, spread, steps):
    rng = np.random.default_rng(seed)
    x, u = _state(rng, n, cols)
    params = draw_airframes(n, VP, AirframeSpread(), rng) if spread else VP
    alpha = rng.uniform(0.7, 1.1, n)
    wind = rng.normal(0, 4, (n, 3))
    want = x
    for _ in range(steps):
        want = rk4_step(0.0, want, u, 0.005, params, alpha, wind)
    got = integrate(x, u, 0.005, steps, params, alpha, wind)
    assert got.shape == x.shape and got.flags.c_contiguous
    assert np.array_equal(got, want)
    assert np.array_equal(x, _state(np.random.default_rng(seed), n, cols)[0])      # the input is left alone


@given(st.integers(0, 2 ** 32 - 1), st.integers(2, 20), st.sampled_from([8, 9]))
@settings(max_examples=30, deadline=None)
def test_a_kept_integrator_carries_nothing_from_one_period_to_the_next(seed, n, cols):
    rng = np.random.default_rng(seed)
    params = draw_airframes(n, VP, AirframeSpread(), rng)
    keep = FleetIntegrator(params, n, cols)
    for dt in (0.005, 0.005, 0.01):                       # the same step twice, then another
        x, u = _state(rng, n, cols)
        alpha, wind = rng.uniform(0.7, 1.1, n), rng.normal(0, 4, (n, 3))
        want = rk4_step(0.0, rk4_step(0.0, x, u, dt, params, alpha, wind), u, dt, params, alpha, wind)
        got = keep(x, u, dt, 2, alpha, wind)
        assert np.array_equal(got, want)
        got[:] = np.nan                                   # the caller's copy: not the integrator's arrays
    with pytest.raises(ValueError, match="integrator is for"):
        keep(np.zeros((n + 1, cols)), np.zeros((n + 1, 3)), 0.005, 1, np.ones(n + 1), np.zeros((n + 1, 3)))


def test_fleet_integrate_moves_the_fleet_like_the_model():
    # Hover thrust, level, in still air: nothing moves; full thrust tilted: the drone accelerates as `dynamics`
    # says (the bit-equality above would also hold for an integrator that returned its input).
    n = 3
    x = np.zeros((n, 9))
    x[:, 8] = G
    u = np.tile([G, 0.0, 0.0], (n, 1))
    still = integrate(x, u, 0.005, 4, VP, np.ones(n), np.zeros((n, 3)))
    assert np.allclose(still, x, atol=1e-12)
    u[1, 2] = 0.3
    moved = integrate(x, u, 0.005, 4, VP, np.ones(n), np.zeros((n, 3)))
    assert moved[1, 3] > 0.0 and moved[1, 7] > 0.0 and np.allclose(moved[[0, 2]], x[[0, 2]], atol=1e-12)
    # theta' of `dynamics` at the start, over the period: (K theta_ref - 0) / tau
    rate = dynamics(0.0, x, u, VP, np.ones(n), np.zeros((n, 3)))[1, 7]
    assert 0.5 * rate * 0.02 < moved[1, 7] < rate * 0.02


def _reference(rng, n, k):
    breaks = np.cumsum(np.concatenate([[0.0], rng.uniform(0.5, 3.0, k)]))
    trs = [Trajectory(breaks, rng.normal(0, 1, (6, k, 3))) for _ in range(n)]
    return SimpleNamespace(trajectories=trs), breaks


def _plain_evaluate(ref, t):
    # FleetReference.evaluate as it was: a fresh interval search and gather, Horner, masks.
    b = ref.breaks
    tt = np.minimum(np.maximum(t, b[0]), b[-1])
    k = np.minimum(np.maximum(np.searchsorted(b, tt, side="right") - 1, 0), len(b) - 2)
    tau = (tt - b[k])[:, None]
    cc = ref.coeffs[:, k, np.arange(len(tt)), :]
    val = cc[0]
    for m in range(1, cc.shape[0]):
        val = val * tau + cc[m]
    inside = ((t >= b[0]) & (t <= b[-1]))[:, None]
    return val[:, 0:3], np.where(inside, val[:, 3:6], 0.0), np.where(inside, val[:, 6:9], 0.0)


@given(st.integers(0, 2 ** 32 - 1), st.integers(2, 12), st.integers(1, 6))
@settings(max_examples=40, deadline=None)
def test_fleet_reference_with_its_cached_pieces_matches_a_fresh_lookup(seed, n, k):
    rng = np.random.default_rng(seed)
    show, breaks = _reference(rng, n, k)
    ref = FleetReference(show, np.arange(n))
    t = np.full(n, -1.0) + rng.normal(0, 0.01, n)
    # Forward in small steps through every piece and past the end (the cache kept, then renewed at each
    # break), then jumps back and forth, exact breaks and the end included.
    times = [t + s for s in np.arange(0.0, breaks[-1] + 2.0, 0.05)]
    times += [rng.uniform(-1, breaks[-1] + 1, n) for _ in range(20)]
    times += [np.full(n, b) for b in breaks] + [np.full(n, breaks[-1]), np.full(n, breaks[0])]
    for tt in times:
        got = ref.evaluate(tt)
        want = _plain_evaluate(ref, tt)
        for g, w in zip(got, want):
            assert np.array_equal(g, w)


def _plain_invert(u_v, vehicle):
    tilt_max = math.radians(vehicle.max_tilt_deg)
    k_phi, k_theta = vehicle.attitude_gain
    f = u_v + np.array([0.0, 0.0, G])
    f[:, 2] = np.maximum(f[:, 2], 0.2 * G)
    horiz = np.hypot(f[:, 0], f[:, 1])
    limit = f[:, 2] * math.tan(tilt_max)
    scale = np.where(horiz > limit, limit / np.maximum(horiz, 1e-12), 1.0)
    f[:, 0] *= scale
    f[:, 1] *= scale
    norm = np.sqrt(f[:, 0] ** 2 + f[:, 1] ** 2 + f[:, 2] ** 2)
    thrust = np.minimum(norm, vehicle.max_thrust_g * G)
    phi = np.arcsin(np.minimum(np.maximum(-f[:, 1] / np.maximum(norm, 1e-9), -1.0), 1.0))
    return np.column_stack([thrust, phi / k_phi, np.arctan2(f[:, 0], f[:, 2]) / k_theta])


@given(st.integers(0, 2 ** 32 - 1), st.integers(2, 30), st.sampled_from([0.1, 2.0, 30.0]))
@settings(max_examples=60, deadline=None)
def test_invert_matches_the_plain_formulas_saturated_or_not(seed, n, scale):
    u_v = np.random.default_rng(seed).normal(0, scale, (n, 3))
    got = invert(u_v.copy(), VP)
    assert np.array_equal(got, _plain_invert(u_v.copy(), VP))
    if scale == 30.0 and n >= 10:                        # the tilt limit is reached somewhere: its branch runs
        fz = np.maximum(u_v[:, 2] + G, 0.2 * G)
        assert (np.hypot(u_v[:, 0], u_v[:, 1]) > fz * math.tan(math.radians(VP.max_tilt_deg))).any()


@given(st.integers(0, 2 ** 32 - 1), st.integers(1, 20), st.floats(0.0, 1.0))
@settings(max_examples=60, deadline=None)
def test_repeat_counts_with_the_no_repeat_shortcut(seed, n, p_repeat):
    rng = np.random.default_rng(seed)
    count = rng.integers(0, 6, (2, n))
    last = rng.normal(size=(2, n, 3))
    reading = np.where(rng.random((2, n, 1)) < p_repeat, last, rng.normal(size=(2, n, 3)))
    reading[..., 0] = np.where(rng.random((2, n)) < 0.2, last[..., 0], reading[..., 0])   # one axis only
    want = np.where(np.all(reading == last, axis=-1), count + 1, 0)
    got = count_repeats(count, last, reading)
    assert got.dtype == want.dtype and np.array_equal(got, want)
    assert np.array_equal(count_repeats(count, np.full_like(last, np.nan), reading), np.zeros_like(count))


@given(st.integers(0, 2 ** 32 - 1), st.integers(2, 30))
@settings(max_examples=60, deadline=None)
def test_world_to_body_is_rotation_transposed_bit_for_bit(seed, n):
    rng = np.random.default_rng(seed)
    phi, theta, f = rng.normal(0, 0.6, n), rng.normal(0, 0.6, n), rng.normal(0, 10, (n, 3))
    want = np.einsum("nji,nj->ni", rotation(phi, theta), f)
    got = world_to_body(phi, theta, f)
    assert np.array_equal(got, want)
    assert np.allclose(np.einsum("nij,nj->ni", rotation(phi, theta), got), f, atol=1e-9)


@given(st.integers(0, 2 ** 32 - 1), st.integers(2, BRUTE_FORCE_MAX + 10), st.sampled_from([0.5, 5.0, 50.0]))
@settings(max_examples=60, deadline=None)
def test_closest_pair_without_a_tree_is_the_trees_to_the_bit(seed, n, spread):
    rng = np.random.default_rng(seed)
    p = rng.normal(0, spread, (n, 3))
    up = rng.random(n) > 0.2
    got = closest_airborne_pair(p, up)
    rows = np.nonzero(up)[0]
    if len(rows) < 2:
        assert got is None
        return
    dist, idx = cKDTree(p[rows]).query(p[rows], k=2)
    j = int(np.argmin(dist[:, 1]))
    a, b = int(rows[j]), int(rows[idx[j, 1]])
    assert got == (float(dist[j, 1]), min(a, b), max(a, b))
