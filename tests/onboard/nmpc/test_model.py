"""The NMPC's prediction model against the emulator's plant, and the disturbance estimate."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.dynamics import dynamics, integrate
from onboard.nmpc.model import NmpcParams, continuous_dynamics, discrete_dynamics, input_bounds, update_disturbance
from onboard.params import G, VehicleParams

VP = VehicleParams()
angle = st.floats(-0.6, 0.6)
speed = st.floats(-5.0, 5.0)


@settings(max_examples=60, deadline=None)
@given(v=st.tuples(speed, speed, speed), att=st.tuples(angle, angle), thrust=st.floats(0.3 * G, 2 * G),
       refs=st.tuples(angle, angle), wind=st.tuples(speed, speed, speed), alpha=st.floats(0.7, 1.0))
def test_symbolic_model_is_the_emulators_model(v, att, thrust, refs, wind, alpha):
    # The paper's v' = R [0, 0, alpha T] - g e_z - A v + W is the plant's drag on air-relative velocity
    # when W = A w.
    x = np.array([[1.0, -2.0, 3.0, *v, *att]])
    u = np.array([[thrust, *refs]])
    w = np.array([wind])
    plant = dynamics(0.0, x, u, VP, np.array([alpha]), w)[0]
    f = continuous_dynamics(VP)
    model = np.asarray(f(x[0], u[0], np.asarray(VP.drag_per_s) * w[0], alpha)).ravel()
    assert np.allclose(model, plant, atol=1e-10)


def test_the_discretisation_predicts_the_200_hz_plant_to_a_millimetre_over_the_horizon():
    p = NmpcParams()
    F = discrete_dynamics(VP, p)
    rng = np.random.default_rng(3)
    x = np.zeros(8)
    x[2] = 5.0
    xs = x[None].copy()
    worst = 0.0
    for _ in range(p.horizon):                  # 2 s of tilting manoeuvres, inputs changing every 0.1 s
        u = np.array([G * rng.uniform(0.8, 1.3), *rng.uniform(-0.4, 0.4, 2)])
        x = np.asarray(F(x, u, np.zeros(3), 1.0)).ravel()
        xs = integrate(xs, u[None], 1.0 / VP.physics_hz, int(VP.physics_hz * p.dt_s), VP, np.ones(1), np.zeros((1, 3)))
        worst = max(worst, float(np.linalg.norm(x[0:3] - xs[0, 0:3])))
    assert worst < 2e-3
    assert worst > 0.0                          # a different integration, not the same numbers


def test_hover_is_an_equilibrium_of_the_discrete_model():
    F = discrete_dynamics(VP, NmpcParams())
    x = np.array([0.0, 0.0, 3.0, 0, 0, 0, 0, 0])
    assert np.allclose(np.asarray(F(x, [G, 0, 0], np.zeros(3), 1.0)).ravel(), x, atol=1e-12)
    # A disturbance or a thrust deficit moves it.
    assert np.asarray(F(x, [G, 0, 0], [0.5, 0, 0], 1.0)).ravel()[3] > 0.04
    assert np.asarray(F(x, [G, 0, 0], np.zeros(3), 0.9)).ravel()[5] < -0.09


@settings(max_examples=40, deadline=None)
@given(w=st.tuples(*[st.floats(-1.5, 1.5)] * 3), gain=st.floats(0.1, 1.0))
def test_the_estimate_learns_a_constant_disturbance(w, gain):
    # The model predicts v + W_hat dt; the plant moves with v + W dt: the error shrinks by (1 - gain) a step.
    w = np.array(w)
    est = np.zeros(3)
    dt = 0.1
    for _ in range(60):
        v_pred = est * dt
        v_true = w * dt
        est = update_disturbance(est, v_true, v_pred, dt, gain)
    assert np.allclose(est, w, atol=1.5 * (1 - gain) ** 60 + 1e-9)
    assert np.array_equal(update_disturbance(est, np.ones(3), np.zeros(3), dt, 0.0), est)


def test_input_bounds_follow_the_limits():
    lo, hi = input_bounds(NmpcParams(thrust_range_g=(0.5, 1.5), max_tilt_deg=30.0))
    assert lo == pytest.approx([0.5 * G, -np.radians(30), -np.radians(30)])
    assert hi == pytest.approx([1.5 * G, np.radians(30), np.radians(30)])


def test_d_min_and_gamma():
    p = NmpcParams()
    assert p.d_min_m == pytest.approx(0.55 * 1.1)
    assert p.gamma_per_m * p.d_min_m == pytest.approx(p.gamma_d_min)
