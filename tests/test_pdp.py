"""PDP's dx/dtheta against central finite differences of the whole OCP solution map."""

import numpy as np
import pytest

from oip_drake.models import get_model
from oip_drake.ocp import NewtonOCPSolver, NewtonOptions
from oip_drake.pdp import solution_sensitivity

TIGHT = NewtonOptions(gradient_tolerance=1e-12, max_iterations=200)


def _finite_difference_sensitivity(solver, theta, x0, horizon, base):
    columns = []
    for j in range(theta.shape[0]):
        h = 1e-5 * max(1.0, abs(theta[j]))
        plus, minus = theta.copy(), theta.copy()
        plus[j] += h
        minus[j] -= h
        x_plus = solver.solve(plus, x0, horizon, initial_controls=base.controls).states
        x_minus = solver.solve(minus, x0, horizon, initial_controls=base.controls).states
        columns.append((x_plus - x_minus) / (2 * h))
    return np.stack(columns, axis=-1)  # (N + 1, n, s)


@pytest.mark.parametrize("name, goal_position", [("quadrotor", (2.0, 10.0, 1.0)), ("point-mass", None)])
def test_pdp_matches_finite_differences(name, goal_position):
    model = get_model(name)
    solver = NewtonOCPSolver(model, 0.15, TIGHT)
    theta = model.default_theta()
    if goal_position is not None:
        theta[model.parameter_layout.goal_slice] = model.goal_from_position(goal_position)
    x0 = model.default_initial_state()
    if name == "quadrotor":
        x0[3:6] = [0.3, -0.2, 0.1]  # a moving start makes every block of theta matter
        x0[10:13] = [0.05, -0.02, 0.03]
    horizon = 20
    base = solver.solve(theta, x0, horizon)
    assert base.converged
    pdp = solution_sensitivity(solver.derivatives, base, theta).state
    fd = _finite_difference_sensitivity(solver, theta, x0, horizon, base)
    norms = np.linalg.norm(pdp.reshape(-1, theta.shape[0]), axis=0)
    significant = norms > 1e-6 * norms.max()
    excluded = [model.parameter_layout.labels[j] for j in np.flatnonzero(~significant)]
    # The only negligible sensitivity: d R(q_g) / d q_w vanishes at q_g = [1, 0, 0, 0].
    assert set(excluded) <= {"goal_qw"}, excluded
    for j in np.flatnonzero(significant):
        error = np.linalg.norm(fd[..., j] - pdp[..., j]) / norms[j]
        assert error <= 1e-5, (model.parameter_layout.labels[j], error)


def test_forward_pass_stops_at_requested_index(quadrotor):
    solver = NewtonOCPSolver(quadrotor, 0.15)
    theta = quadrotor.default_theta()
    theta[11:14] = (1.0, 2.0, 1.0)
    solution = solver.solve(theta, quadrotor.default_initial_state(), 15)
    full = solution_sensitivity(solver.derivatives, solution, theta)
    partial = solution_sensitivity(solver.derivatives, solution, theta, stop_index=4)
    assert partial.state.shape[0] == 5 and full.state.shape[0] == 16
    np.testing.assert_array_equal(partial.state, full.state[:5])
    np.testing.assert_array_equal(full.state[0], 0.0)
    with pytest.raises(ValueError, match="stop_index"):
        solution_sensitivity(solver.derivatives, solution, theta, stop_index=16)
