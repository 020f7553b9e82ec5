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


@pytest.mark.parametrize(
    "name, goal_position, dt",
    [
        ("quadrotor", (2.0, 10.0, 1.0), 0.15),
        ("point-mass", None, 0.15),
        ("ground-robot", (1.0, -2.0), 0.1),
        ("quadrotor-hardware", (1.0, 0.5, 1.2), 0.1),
        ("drake-acrobot", (0.8, -0.4), 0.05),  # Drake's own equations, Coriolis terms included
    ],
)
def test_pdp_matches_finite_differences(name, goal_position, dt):
    model = get_model(name)
    solver = NewtonOCPSolver(model, dt, TIGHT)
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


def lemma2_sensitivity(derivatives, solution, theta):
    """PDP by the paper's Lemma 2 (an independent recursion in the A, B, M, C, N form)."""
    states, controls, costates = solution.states, solution.controls, solution.costates
    fo = derivatives.first_order(states[:-1], controls, theta)
    F, G = fo.F, fo.G
    H_xx, H_xu, H_uu = derivatives.hessians(states[:-1], controls, costates[1:], theta)
    E, H_xtheta, H_utheta = derivatives.parameter_terms(states[:-1], controls, costates[1:], theta)
    _, _, h_xx, h_xtheta = derivatives.final(states[-1], theta)
    horizon, n, s = E.shape
    X = np.zeros((horizon + 1, n, s))
    V, W = h_xx, h_xtheta
    solved = []
    for k in range(horizon - 1, -1, -1):
        Huu_inv = np.linalg.inv(H_uu[k])
        A = F[k] - G[k] @ Huu_inv @ H_xu[k].T
        B = G[k] @ Huu_inv @ G[k].T
        M = E[k] - G[k] @ Huu_inv @ H_utheta[k]
        C = H_xx[k] - H_xu[k] @ Huu_inv @ H_xu[k].T
        N = H_xtheta[k] - H_xu[k] @ Huu_inv @ H_utheta[k]
        inverse = np.linalg.inv(np.eye(n) + V @ B)
        solved.append((V, W, A, M, Huu_inv, inverse))
        W = A.T @ inverse @ (W + V @ M) + N
        V = C + A.T @ inverse @ V @ A
    solved.reverse()
    for k in range(horizon):
        V, W, A, M, Huu_inv, inverse = solved[k]
        U = -Huu_inv @ (H_xu[k].T @ X[k] + H_utheta[k] + G[k].T @ inverse @ (V @ A @ X[k] + V @ M + W))
        X[k + 1] = F[k] @ X[k] + G[k] @ U + E[k]
    return X


def test_fused_pdp_equals_the_lemma2_recursion_and_the_separate_pass(quadrotor, monkeypatch):
    """The parameter columns of the solver's last backward pass give PDP's derivative."""
    import oip_drake.ocp

    def no_separate_pass(*args, **kwargs):
        raise AssertionError("the solver ran a separate PDP pass")

    monkeypatch.setattr(oip_drake.ocp, "solution_pass", no_separate_pass)
    solver = NewtonOCPSolver(quadrotor, 0.15, TIGHT)
    theta = quadrotor.default_theta()
    theta[11:14] = (2.0, 10.0, 1.0)
    x0 = quadrotor.default_initial_state()
    x0[3:6] = [0.3, -0.2, 0.1]
    solution = solver.solve(theta, x0, 30, parameter_sensitivity=True)
    assert solution.converged and solution.solution_pass.parameter_feedforward is not None
    fused = solution_sensitivity(solver.derivatives, solution, theta).state
    solution.solution_pass = None
    separate = solution_sensitivity(solver.derivatives, solution, theta).state
    reference = lemma2_sensitivity(solver.derivatives, solution, theta)
    scale = np.abs(reference).max()
    np.testing.assert_allclose(fused, separate, rtol=0, atol=1e-10 * scale)
    assert np.abs(fused - reference).max() <= 1e-6 * scale


def test_initial_state_sensitivity_matches_finite_differences(quadrotor):
    """Phi_k = dx_k/dx_0, the closed-loop transition of the solution, against re-solved problems."""
    solver = NewtonOCPSolver(quadrotor, 0.15, TIGHT)
    theta = quadrotor.default_theta()
    theta[11:14] = (2.0, 10.0, 1.0)
    x0 = quadrotor.default_initial_state()
    x0[3:6] = [0.3, -0.2, 0.1]
    horizon = 20
    base = solver.solve(theta, x0, horizon, parameter_sensitivity=True)
    Phi = solution_sensitivity(solver.derivatives, base, theta, initial_state=True).initial_state
    assert Phi.shape == (horizon + 1, 13, 13)
    np.testing.assert_array_equal(Phi[0], np.eye(13))
    for j in range(13):
        h = 1e-6
        plus, minus = x0.copy(), x0.copy()
        plus[j] += h
        minus[j] -= h
        x_plus = solver.solve(theta, plus, horizon, initial_controls=base.controls).states
        x_minus = solver.solve(theta, minus, horizon, initial_controls=base.controls).states
        fd = (x_plus - x_minus) / (2 * h)
        error = np.abs(fd - Phi[:, :, j]).max() / max(1.0, np.abs(Phi[:, :, j]).max())
        assert error <= 1e-6, (j, error)


@pytest.mark.parametrize("name", ["quadrotor", "point-mass"])
def test_the_warm_start_predictor_is_the_tail_solution_to_first_order(name):
    """predicted_solution (the estimator's warm start) against tight re-solves of the tail
    problem with theta and the start state changed by h: its error is second order in h (it
    falls about 4x when h halves) and a small fraction of the change it predicts; a predictor
    with the wrong sign or without the correction fails both."""
    from oip_drake.pdp import predicted_solution

    model = get_model(name)
    solver = NewtonOCPSolver(model, 0.15, TIGHT)
    theta = model.default_theta()
    if name == "quadrotor":
        theta[model.parameter_layout.goal_slice] = model.goal_from_position((2.0, 10.0, 1.0))
    x0 = model.default_initial_state()
    horizon, offset = 20, 2
    base = solver.solve(theta, x0, horizon, parameter_sensitivity=True)
    assert base.converged and base.solution_pass is not None
    rng = np.random.default_rng(3)
    direction = np.zeros_like(theta)
    goal = model.parameter_layout.goal_slice
    direction[goal] = rng.normal(size=goal.stop - goal.start)
    direction[0] = 0.1 * theta[0]  # a dynamics parameter too
    start_direction = np.zeros(model.state_size)
    start_direction[list(model.position_state_indices)] = rng.normal(size=len(model.position_state_indices))
    errors, changes = [], []
    for h in (1e-3, 5e-4):
        new_theta, new_start = theta + h * direction, base.states[offset] + h * start_direction
        predicted = predicted_solution(
            base.solution_pass, base.states, base.controls, base.costates, offset, new_theta, new_start
        )
        exact = solver.solve(new_theta, new_start, horizon - offset, initial_controls=base.controls[offset:])
        assert exact.converged
        truth = (exact.states, exact.controls, exact.costates)
        old = (base.states[offset:], base.controls[offset:], base.costates[offset:])
        errors.append([np.abs(p - t).max() for p, t in zip(predicted, truth, strict=True)])
        changes.append([np.abs(t - o).max() for t, o in zip(truth, old, strict=True)])
    errors, changes = np.array(errors), np.array(changes)
    assert np.all(errors[0] < 1e-2 * changes[0]), (errors, changes)  # states, controls, costates
    ratio = errors[0] / errors[1]
    assert np.all((ratio > 3.0) & (ratio < 5.0)), ratio
