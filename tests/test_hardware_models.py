"""The hardware-experiment models: derivatives against AutoDiffXd and finite differences, equations."""

import numpy as np
import pytest
from conftest import assert_symbolic_matches_autodiff

from oip_drake.agent import simulate_agent
from oip_drake.derivatives import AutoDiffDerivatives, derivatives_for
from oip_drake.models import get_model
from oip_drake.models.quadrotor import Quadrotor
from oip_drake.scenarios import Scenario

NAMES = ["quadrotor-hardware", "ground-robot"]


def _random_point(model, rng, samples=4):
    x = model.default_initial_state() + 0.3 * rng.normal(size=(samples, model.state_size))
    u = model.nominal_input(model.default_theta()) + rng.normal(size=(samples, model.input_size))
    lam = rng.normal(size=(samples, model.state_size))
    theta = model.default_theta() * (1 + 0.2 * rng.uniform(-1, 1, size=model.parameter_size))
    return x, u, lam, theta


@pytest.mark.parametrize("name", NAMES)
def test_symbolic_derivatives_match_autodiff(name):
    model = get_model(name)
    compiled = derivatives_for(model, model.default_dt)
    autodiff = AutoDiffDerivatives(model, model.default_dt)
    x, u, lam, theta = _random_point(model, np.random.default_rng(4))
    assert_symbolic_matches_autodiff(compiled, autodiff, x, u, lam, theta)


@pytest.mark.parametrize("name", NAMES)
def test_first_derivatives_match_finite_differences(name):
    model = get_model(name)
    dt = model.default_dt
    compiled = derivatives_for(model, dt)
    x, u, _, theta = (a[0] if a.ndim > 1 else a for a in _random_point(model, np.random.default_rng(5), 1))
    first = compiled.first_order(x[None], u[None], theta)
    h = 1e-6
    for argument, jacobian, cost_gradient in ((0, first.F[0], first.l_x[0]), (1, first.G[0], first.l_u[0])):
        values = [x, u]
        for j in range(values[argument].shape[0]):
            plus, minus = [v.copy() for v in values], [v.copy() for v in values]
            plus[argument][j] += h
            minus[argument][j] -= h
            np.testing.assert_allclose(
                (compiled.step(*plus, theta) - compiled.step(*minus, theta)) / (2 * h),
                jacobian[:, j],
                atol=1e-6,
            )
            difference = model.running_cost(*plus, theta) - model.running_cost(*minus, theta)
            assert difference / (2 * h) == pytest.approx(cost_gradient[j], abs=1e-5)


def test_quadrotor_hardware_reuses_the_quadrotor_with_fixed_torque_coefficient_and_gravity():
    model = get_model("quadrotor-hardware")
    reference = Quadrotor(gravity=9.81)
    theta = model.default_theta()
    rng = np.random.default_rng(6)
    x, u = model.default_initial_state() + 0.1 * rng.normal(size=13), 2.7 + rng.normal(size=4)
    np.testing.assert_allclose(
        model.continuous_dynamics(x, u, theta[:5]), reference.continuous_dynamics(x, u, [*theta[:5], 0.02])
    )
    hover = model.default_initial_state()
    np.testing.assert_allclose(
        model.continuous_dynamics(hover, model.nominal_input(theta), theta[:5]), 0, atol=1e-14
    )
    # Running cost at hover thrust: 0.1 ||u||^2, no altitude term at z = 0.6, minus the repulsion.
    u_hover = model.nominal_input(theta)
    expected = 0.1 * u_hover @ u_hover - 0.0004 * 25.0
    assert model.running_cost(hover, u_hover, theta) == pytest.approx(expected)
    lower = hover.copy()
    lower[2] = 0.5
    assert model.running_cost(lower, u_hover, theta) == pytest.approx(expected + 100 * 0.01)
    # Final cost: w_r ||r - r_g||^2 + w_v ||v||^2 + w_q (3 - trace R) + w_w ||w||^2.
    state = hover.copy()
    state[3:6] = [0.1, 0.0, 0.0]
    state[6:10] = [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]
    state[10:13] = [0.0, 0.0, 0.2]
    r_error = hover[:3] - theta[10:13]
    assert model.final_cost(state, theta) == pytest.approx(
        10 * r_error @ r_error + 11 * 0.01 + 96 * 2.0 + 11 * 0.04
    )
    assert model.parameter_layout.labels == (
        "Jx", "Jy", "Jz", "mass", "l", "w_d", "w_r", "w_v", "w_q", "w_w", "goal_rx", "goal_ry", "goal_rz",
    )  # fmt: skip
    np.testing.assert_allclose(model.goal_from_position([1, 2, 3]), [1, 2, 3])


def test_ground_robot_equations():
    model = get_model("ground-robot")
    theta = model.default_theta()
    x = np.array([1.0, 2.0, np.pi / 2])
    np.testing.assert_allclose(
        model.continuous_dynamics(x, np.array([1.0, 0.5, 0.3]), theta[:0]), [-0.5, 1.0, 0.3]
    )
    u = np.array([1.0, 2.0, 3.0])
    w_d, wu1, wu2, wu3, w_x = theta[:5]
    assert model.running_cost(x, u, theta) == pytest.approx(wu1 + 4 * wu2 + 9 * wu3 - w_d * (1 + 4.5**2))
    assert model.final_cost(x, theta) == pytest.approx(w_x * ((1 - 1.5) ** 2 + (2 + 5) ** 2))


@pytest.mark.parametrize("name", NAMES)
def test_agent_reaches_near_its_goal_and_scenarios_accept_the_model(name):
    model = get_model(name)
    goal = model.default_theta()[model.parameter_layout.goal_slice]
    states, _ = simulate_agent(model, model.default_dt, 60, model.default_theta(), [(0, goal)])
    positions = list(model.position_state_indices)
    start = np.linalg.norm(states[0, positions] - goal)
    assert np.linalg.norm(states[-1, positions] - goal) < 0.25 * start
    scenario = Scenario(model=name, dt=0.1, horizon=60, memory=10, goal_schedule=[(0, tuple(goal))])
    assert scenario.true_theta_array().shape == (model.parameter_size,)
    assert scenario.filter_settings().measurement_covariance.shape == (model.state_size,) * 2
