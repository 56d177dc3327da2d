"""Route shapes: where drones step out, how they brake, layers and ground slots."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from choreography.contingency.proof import Nominal
from choreography.contingency.routes import (BACKUP_GPS_ERROR_M, Departure, RouteOptions, StepOutError,
                                             landing_shape, return_shape, step_out_directions, stop_points)
from choreography.showfile.plan import quintic_join, shape_pieces
from choreography.source import VehicleLimits

LIM = VehicleLimits(6.0, 2.5, 2.0, 3.0, 10.0, 1500.0)
PADS = np.column_stack([np.repeat([-3.0, 0.0, 3.0], 3), np.tile([-24.0, -21.0, -18.0], 3), np.zeros(9)])


def _opt(sep=1.5):
    return RouteOptions(sep, 2.5, (80.0, 80.0, 60.0), LIM)


def _wall(spacing=1.5, y=0.0):
    x, z = np.meshgrid([-spacing, 0.0, spacing], [10.0, 10.0 + spacing, 10.0 + 2 * spacing])
    return np.column_stack([x.ravel(), np.full(9, y), z.ravel()])


def _static(p):
    zero = np.zeros_like(p)
    return Departure(0.0, p, zero, zero, lambda t: (p, zero, zero, zero))


def test_a_wall_steps_out_along_its_normal_towards_the_pads():
    u, kind = step_out_directions(_wall(), PADS)
    assert kind == "plane" and np.allclose(u, [0.0, -1.0, 0.0])
    flat = _wall()[:, [0, 2, 1]]                                             # the same grid lying flat
    u, kind = step_out_directions(flat, PADS)                                # flat: no step-out needed
    assert kind == "flat" and not u.any()
    ball = np.array([[np.cos(a) * 5, np.sin(a) * 5, 20 + z] for a in np.linspace(0, 6, 9) for z in (-2, 2)])
    u, kind = step_out_directions(ball, PADS[:2].repeat(9, 0))
    assert kind == "volume" and np.allclose(np.linalg.norm(u, axis=1), 1.0) and np.allclose(u[:, 2], 0.0)


def test_return_routes_from_a_tight_wall_keep_column_order_and_end_on_the_pads():
    p = _wall()
    sh = return_shape(_static(p), PADS, _opt())
    wp = sh.waypoints                                                # (N, L+1, 3)
    assert np.allclose(wp[:, -1], PADS)
    # At rest the glide is the step-out itself, no brake: the whole wall moves by one vector, out of its
    # plane towards the pads, two separations.
    assert sh.glide_s > 0 and sh.join_s == 0
    assert np.allclose(sh.offsets, sh.offsets[0]) and np.allclose(wp[:, 0], p + sh.offsets)
    assert sh.offsets[0, 1] <= -2 * 1.5 + 1e-9 and sh.offsets[0, 0] == 0 == sh.offsets[0, 2]
    layer = wp[:, 1, 2]
    for i in range(9):
        for j in range(9):
            same_column = abs(p[i, 0] - p[j, 0]) < 1e-9
            if same_column and p[i, 2] < p[j, 2]:
                assert layer[i] < layer[j]                          # vertical moves never cross
    assert len({round(z, 6) for z in layer}) >= 3


def test_landing_slots_are_apart_and_below_each_drone():
    p = _wall()
    sh = landing_shape(_static(p), PADS, _opt())
    ground = sh.waypoints[:, -1]
    assert np.allclose(ground[:, 2], 0.0)
    gap = np.linalg.norm(ground[:, None, :2] - ground[None, :, :2], axis=-1) + np.eye(9) * 99
    assert gap.min() >= 1.25 * 1.5 - 1e-9
    # Straight down from where the join left it.
    assert np.allclose(sh.waypoints[:, 0, :2], ground[:, :2])


@given(st.integers(0, 10_000))
@settings(max_examples=40, deadline=None)
def test_the_join_starts_in_the_show_state_and_ends_at_rest(seed):
    rng = np.random.default_rng(seed)
    p0, v0, a0, w0 = rng.normal(0, 3, (4, 5, 3))
    T = rng.uniform(0.5, 8.0)
    c = quintic_join(p0, v0, a0, w0, T)
    for der, want0, want1 in ((0, p0, w0), (1, v0, 0.0), (2, a0, 0.0)):
        cc = c
        for _ in range(der):
            cc = cc[:-1] * np.arange(cc.shape[0] - 1, 0, -1)[:, None, None]
        at = lambda t: sum(cc[m] * t ** (cc.shape[0] - 1 - m) for m in range(cc.shape[0]))  # noqa: E731
        assert np.allclose(at(0.0), want0) and np.allclose(at(T), want1, atol=1e-9)


def test_a_moving_ring_glides_out_on_top_of_the_show(walls_tight):
    nom = Nominal(walls_tight)
    t = 50.0                                                         # the ring turning
    p, v, a = nom.state(t)
    assert np.abs(v).max() > 0.1
    dep = Departure(t, p, v, a, lambda s: nom.state(s, 4), lambda ts: nom.states(ts, 4))
    sh = return_shape(dep, walls_tight.home, _opt())
    assert sh.glide_s > 0 and np.allclose(sh.offsets, sh.offsets[0])  # one vector: the ring keeps its spacing
    b, c = shape_pieces(sh, t, nom.breaks, nom.coeffs)
    # During the glide every drone is its show position plus the same growing offset.
    mid = t + sh.glide_s / 2
    k = np.searchsorted(b, mid, side="right") - 1
    route = sum(c[m, k] * (mid - b[k]) ** (5 - m) for m in range(6))
    assert np.allclose(route - nom.state(mid)[0], (route - nom.state(mid)[0])[0], atol=1e-9)
    gap = np.linalg.norm(route[:, None] - route[None], axis=-1) + np.eye(len(route)) * 99
    assert gap.min() >= 1.5 - 1e-6


def test_stop_points_are_the_quintic_brakes_rest():
    p, v, a = np.zeros((1, 3)), np.array([[4.0, 0, 0]]), np.array([[1.0, 0, 0]])
    assert np.allclose(stop_points(p, v, a, 2.0), [[4.0 + 1.0 / 3.0, 0, 0]])
    assert pytest.approx(0.0) == stop_points(p, np.zeros((1, 3)), np.zeros((1, 3)), 5.0).sum()


def test_the_backup_gps_error_allowed_for_is_the_emulated_receivers_bound():
    from onboard.params import SensorParams
    from onboard.sensors import backup_error_bound_m

    assert BACKUP_GPS_ERROR_M == pytest.approx(backup_error_bound_m(SensorParams()))


def test_a_return_on_the_backup_gps_steps_out_by_the_separation_plus_its_error():
    # At 1.5 m spacing two separations (3 m) is less than a drone navigating on the backup GPS may be off
    # by plus the separation: an RTK-lost return steps out 1.5 + 3 m.
    p = _wall()
    plain = return_shape(_static(p), PADS, _opt())
    assert np.allclose(np.linalg.norm(plain.offsets, axis=1), 3.0)
    rtk = return_shape(_static(p), PADS, dataclasses.replace(_opt(), gps_error_m=3.0))
    assert np.allclose(np.linalg.norm(rtk.offsets, axis=1), 4.5)
    assert np.allclose(rtk.offsets, rtk.offsets[0]) and rtk.offsets[0, 1] < 0


def test_a_wall_with_no_room_to_step_out_that_far_is_refused():
    # The zone is 8 m deep: 3 m either side of the wall fits, 4.5 m does not.
    p = _wall()
    opt = dataclasses.replace(_opt(), zone_m=(80.0, 8.0, 60.0))
    pads = PADS * [1.0, 0.0, 1.0]
    return_shape(_static(p), pads, opt)
    with pytest.raises(StepOutError) as err:
        return_shape(_static(p), pads, dataclasses.replace(opt, gps_error_m=3.0))
    assert err.value.need_m == pytest.approx(4.5) and err.value.got_m < 4.5


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2 ** 31 - 1), st.integers(2, 60), st.floats(0.5, 4.0))
def test_the_near_pairs_layer_blocks_and_step_crossings_are_the_all_pairs_answers(seed, n, clear):
    # The k-d tree versions (large fleets) must give the same answer as looking at every pair.
    from scipy.spatial import cKDTree

    from choreography.contingency.routes import _crosses_many, _static_layer_blocks, _static_layer_blocks_near

    rng = np.random.default_rng(seed)
    x = rng.uniform([-10, -10, 3], [10, 10, 20], (n, 3))
    w0 = x + rng.normal(0, 1.5, (n, 3))
    pads = np.column_stack([rng.uniform(-12, 12, (n, 2)), np.zeros(n)])
    over = rng.random(n) < 0.1
    pads[over, :2] = w0[over, :2]
    layers = np.arange(4.0, 30.0, 1.7)
    assert np.array_equal(_static_layer_blocks_near(w0, pads, x, layers, clear, over),
                          _static_layer_blocks(w0, pads, x, layers, clear, over))
    tree = cKDTree(x)
    for v in range(min(n, 6)):
        g = x[v, :2] + rng.normal(0, 6, (12, 2))
        dist = np.linalg.norm(g - x[v, :2], axis=1)
        assert np.array_equal(_crosses_many(x, v, g, dist, clear, tree), _crosses_many(x, v, g, dist, clear))


@given(st.lists(st.booleans(), min_size=1, max_size=300), st.floats(0.0, 20.0), st.sampled_from([8.0, 60.0]))
@settings(max_examples=300, deadline=None)
def test_the_batched_join_search_finds_what_the_one_at_a_time_search_finds(bits, lo, longest):
    # The glide and brake searches ask for several durations at once; the answer (or the refusal) must
    # be the one the search trying one duration at a time gives, whatever the predicate.
    from choreography.contingency.routes import ShapeError, _search

    def ok(t):
        return bits[int(round(t / 0.25)) % len(bits)]

    def one_at_a_time(step=0.25):
        # Whole seconds up from the first multiple of the step >= lo, then back a step while it holds.
        t = first = max(step, math.ceil(lo / step - 1e-9) * step)
        while t <= longest + 1e-9 and not ok(t):
            t += 4 * step
        if t > longest + 1e-9:
            return None
        while t - step >= first - 1e-9 and ok(t - step):
            t -= step
        return t

    try:
        batched = _search(lambda ts: np.array([ok(float(t)) for t in ts]), lo, longest_s=longest)
    except ShapeError:
        batched = None
    assert batched == one_at_a_time()


@pytest.mark.parametrize("t", [50.0])
def test_the_limit_checks_of_several_join_durations_at_once_are_each_durations(walls_tight, t):
    from choreography.contingency.routes import _brakes_ok, _glides_ok

    nom = Nominal(walls_tight)
    p, v, a = nom.state(t)
    dep = Departure(t, p, v, a, lambda s: nom.state(s, 4), lambda ts: nom.states(ts, 4))
    lim = _opt().limits
    off = np.tile([0.0, 3.0, 0.0], (len(p), 1))
    durations = np.arange(0.25, 8.01, 0.25)
    for check in (lambda ts: _glides_ok(dep, off, ts, lim, 0.97),
                  lambda ts: _brakes_ok(p + off, v, a, p + off + v, ts, lim, 0.97)):
        many = check(durations)
        assert many.any() and not many.all()                         # both answers occur
        assert many.tolist() == [bool(check(np.array([d]))[0]) for d in durations]
