"""One UAV's NMPC: tracking, the three avoidance strategies, warm starts, the soft constraint, failures."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.nmpc.controller import FAR_M, Nmpc, avoidance_weight
from onboard.nmpc.model import NmpcParams, discrete_dynamics, input_bounds
from onboard.params import G, VehicleParams

VP = VehicleParams()
P = NmpcParams(horizon=12)
N = P.horizon


def hover_at(p) -> np.ndarray:
    x = np.zeros(8)
    x[0:3] = p
    return x


def ramp(start, velocity, t0: float = 0.0) -> np.ndarray:
    """y_ref (N, 6): from `start` at constant velocity, at t0 + dt .. t0 + N dt."""
    tau = t0 + P.dt_s * np.arange(1, N + 1)
    return np.hstack([np.asarray(start) + tau[:, None] * np.asarray(velocity), np.tile(velocity, (N, 1))])


HOVER = np.array([G, 0.0, 0.0])


def test_classical_plan_tracks_obeys_the_model_and_the_limits():
    ctrl = Nmpc("classical", VP, P)
    x0 = hover_at([0.5, -0.3, 2.8])                 # 0.6 m off a hover reference at (0, 0, 3)
    plan = ctrl.solve(x0, HOVER, ramp([0, 0, 3], [0, 0, 0]))
    assert plan.success and plan.iterations > 0 and plan.cpu_s > 0
    assert np.array_equal(plan.x[0], x0)
    F = discrete_dynamics(VP, P)
    for k in range(N):                              # multiple shooting: the gaps are closed
        nxt = np.asarray(F(plan.x[k], plan.inputs[k], np.zeros(3), 1.0)).ravel()
        assert np.allclose(nxt, plan.x[k + 1], atol=1e-6)
    lo, hi = input_bounds(P)
    assert np.all(plan.inputs >= np.array(lo) - 1e-7) and np.all(plan.inputs <= np.array(hi) + 1e-7)
    err0 = np.linalg.norm(plan.x[0, 0:3] - [0, 0, 3])
    assert np.linalg.norm(plan.x[-1, 0:3] - [0, 0, 3]) < 0.5 * err0
    # y'' = -T sin(phi), x'' = T cos(phi) sin(theta): to +y a negative roll, to -x a negative pitch.
    assert plan.u[1] < 0.0 and plan.u[2] < 0.0


def test_constraint_keeps_every_predicted_point_outside_d_s():
    # A neighbour hovers on the reference line ahead: the classical plan flies through it.
    nb = np.tile([1.0, 0.0, 3.0], (N, 1))[None]
    y_ref = ramp([0, 0, 3], [1.0, 0, 0])
    x0 = hover_at([0, 0, 3])
    x0[3] = 1.0
    free = Nmpc("classical", VP, P).solve(x0, HOVER, y_ref)
    assert np.linalg.norm(free.x[1:, 0:3] - nb[0], axis=1).min() < 0.2
    plan = Nmpc("constraint", VP, P, 1).solve(x0, HOVER, y_ref, nb)
    assert plan.success
    d = np.linalg.norm(plan.x[1:, 0:3] - nb[0], axis=1)
    assert d.min() >= P.safety_distance_m + P.constraint_margin_m - 1e-5
    assert d.min() < P.safety_distance_m + 0.05          # it gives way, no more than needed


def test_unused_neighbour_slots_change_nothing():
    y_ref = ramp([0, 0, 3], [0.5, 0.2, 0])
    x0 = hover_at([0.1, 0, 3])
    a = Nmpc("classical", VP, P).solve(x0, HOVER, y_ref)
    for strategy in ("constraint", "cost"):
        b = Nmpc(strategy, VP, P, 3).solve(x0, HOVER, y_ref, np.tile([5.0, 5.0, 3.0], (1, N, 1)))
        assert np.allclose(a.x, b.x, atol=1e-4), strategy
    assert FAR_M > 100


@settings(max_examples=50, deadline=None)
@given(d=st.floats(0.0, 5.0), gamma_d_min=st.floats(1.0, 20.0))
def test_avoidance_weight_is_the_papers_logistic(d, gamma_d_min):
    p = NmpcParams(gamma_d_min=gamma_d_min)
    expected = 1.0 / (1.0 + math.exp(p.gamma_per_m * (d - p.d_min_m)))
    assert avoidance_weight(d, p) == pytest.approx(expected, abs=1e-12)
    assert 0.0 <= avoidance_weight(d, p) <= 1.0


def test_avoidance_weight_is_one_half_at_d_min_and_finite_far_away():
    assert avoidance_weight(P.d_min_m, P) == pytest.approx(0.5)
    assert avoidance_weight(1e6, P) == 0.0 and avoidance_weight(0.0, P) > 0.99


def test_cost_strategy_pushes_away_only_near_d_min():
    # Reference 0.45 m from a hovering neighbour: the cost term moves the plan out; at 2 m it does not.
    x0 = hover_at([0, 0.45, 3])
    y_ref = ramp([0, 0.45, 3], [0, 0, 0])
    near = np.tile([0.0, 0.0, 3.0], (N, 1))[None]
    plan = Nmpc("cost", VP, P, 1).solve(x0, HOVER, y_ref, near)
    assert plan.x[-1, 1] > 0.45 + 0.02
    far = np.tile([0.0, -1.55, 3.0], (N, 1))[None]
    base = Nmpc("classical", VP, P).solve(x0, HOVER, y_ref)
    plan = Nmpc("cost", VP, P, 1).solve(x0, HOVER, y_ref, far)
    assert np.abs(plan.x - base.x).max() < 1e-4
    # A_ij comes from the distance now unless asked to be evaluated on the predicted distances.
    pred = Nmpc("cost", VP, NmpcParams(horizon=N, avoidance_weight="predicted"), 1).solve(x0, HOVER, y_ref, near)
    assert pred.success and pred.x[-1, 1] > 0.45


def test_corridor_holds_the_plan_within_beta_of_the_reference():
    # A reference that sets off at 1.5 m/s from rest: loose tracking lags beyond beta, the corridor may not.
    x0 = hover_at([0, 0, 3])
    y_ref = ramp([0, 0, 3], [1.5, 0, 0])
    slow = NmpcParams(horizon=N, q_position=0.2, q_velocity=0.05)
    lag = Nmpc("classical", VP, slow).solve(x0, HOVER, y_ref)
    assert np.abs(lag.x[1:, 0:3] - y_ref[:, 0:3]).max() > slow.corridor_m + 0.05
    plan = Nmpc("corridor", VP, slow).solve(x0, HOVER, y_ref)
    assert plan.success
    assert np.abs(plan.x[1:, 0:3] - y_ref[:, 0:3]).max() <= slow.corridor_m + 1e-6


def test_the_floor_holds_predictions_above_the_ground():
    plan = Nmpc("classical", VP, P).solve(hover_at([0, 0, 0.3]), HOVER, ramp([0, 0, -1.0], [0, 0, 0]))
    assert plan.success and plan.x[1:, 2].min() >= P.floor_m - 1e-6


def test_warm_start_takes_fewer_iterations_than_a_cold_start():
    ctrl = Nmpc("constraint", VP, P, 1)
    nb = np.tile([1.5, 0.1, 3.0], (N, 1))[None]
    x0 = hover_at([0, 0, 3])
    y_ref = ramp([0, 0, 3], [0.8, 0, 0])
    first = ctrl.solve(x0, HOVER, y_ref, nb)
    # One step later on the same problem: shifted plan, shifted multipliers.
    y_next = ramp([0, 0, 3], [0.8, 0, 0], t0=P.dt_s)
    warm = ctrl.solve(first.x[1], first.u, y_next, np.tile([1.5, 0.1, 3.0], (N, 1))[None])
    ctrl.reset()
    cold = ctrl.solve(first.x[1], first.u, y_next, np.tile([1.5, 0.1, 3.0], (N, 1))[None])
    assert warm.success and cold.success
    assert warm.iterations < cold.iterations
    assert np.allclose(warm.x, cold.x, atol=1e-3)


def test_inside_d_s_the_hard_constraint_fails_and_the_soft_one_gets_out():
    # Already 0.2 m from a hovering neighbour and closing at 1 m/s: no plan keeps d_s at the next step.
    x0 = hover_at([0, 0, 3])
    x0[3] = 1.0
    nb = np.tile([0.2, 0.0, 3.0], (N, 1))[None]
    y_ref = ramp([0, 0, 3], [1.0, 0, 0])
    hard = Nmpc("constraint", VP, P, 1)
    prior = hard.solve(hover_at([-0.1, 0, 3]), HOVER, ramp([-0.1, 0, 3], [1.0, 0, 0]), np.tile([5.0, 0, 3], (N, 1))[None])
    plan = hard.solve(x0, HOVER, y_ref, nb)
    assert prior.success and not plan.success
    # The fallback is the previous plan one step on.
    assert np.allclose(plan.u, prior.inputs[1]) and np.array_equal(plan.x[0], x0)
    soft = Nmpc("constraint", VP, P, 1, soft=True).solve(x0, HOVER, y_ref, nb)
    assert soft.success and soft.violation > 0.0
    d = np.linalg.norm(soft.x[1:, 0:3] - nb[0], axis=1)
    assert d[-1] >= P.safety_distance_m + P.constraint_margin_m - 1e-3     # out by the end of the horizon


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="strategy 'bogus'"):
        Nmpc("bogus", VP, P)
    with pytest.raises(ValueError, match="solver"):
        Nmpc("classical", VP, P, solver="fmincon")
    ctrl = Nmpc("constraint", VP, P, 1)
    with pytest.raises(ValueError, match=r"y_ref must have shape \(12, 6\)"):
        ctrl.solve(hover_at([0, 0, 3]), HOVER, np.zeros((5, 6)))
    with pytest.raises(ValueError, match="neighbours must have shape"):
        ctrl.solve(hover_at([0, 0, 3]), HOVER, ramp([0, 0, 3], [0, 0, 0]), np.zeros((2, N, 3)))


def test_sqp_solver_agrees_with_ipopt():
    x0 = hover_at([0.3, 0, 3])
    y_ref = ramp([0, 0, 3], [0.5, 0, 0])
    nb = np.tile([1.2, 0.0, 3.0], (N, 1))[None]
    a = Nmpc("constraint", VP, P, 1).solve(x0, HOVER, y_ref, nb)
    b = Nmpc("constraint", VP, P, 1, solver="sqpmethod").solve(x0, HOVER, y_ref, nb)
    assert a.success and b.success
    assert np.allclose(a.x[:, 0:3], b.x[:, 0:3], atol=2e-3)
