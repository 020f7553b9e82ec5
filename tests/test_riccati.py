"""The one Riccati routine against a dense solve of the same LQ problem's optimality conditions."""

import numpy as np
import pytest

from oip_drake.riccati import backward_pass, forward_pass, stage_problem


def random_problem(rng, horizon=6, n=3, m=2, columns=3):
    """A convex time-varying LQ problem with several right-hand-side columns."""
    F = rng.normal(size=(horizon, n, n))
    G = rng.normal(size=(horizon, n, m))
    blocks = []
    for _ in range(horizon):
        root = rng.normal(size=(n + m, n + m))
        blocks.append(root @ root.T + 0.5 * np.eye(n + m))
    hessian = np.array(blocks)
    H_xx, H_xu, H_uu = hessian[:, :n, :n], hessian[:, :n, n:], hessian[:, n:, n:]
    linear_x = rng.normal(size=(horizon, n, columns))
    linear_u = rng.normal(size=(horizon, m, columns))
    forcing = rng.normal(size=(horizon, n, columns))
    root = rng.normal(size=(n, n))
    final_hessian = root @ root.T + np.eye(n)
    final_linear = rng.normal(size=(n, columns))
    problem = stage_problem(
        F, G, (H_xx, H_xu, H_uu), linear_x, linear_u, forcing, final_hessian, final_linear
    )
    return problem, (F, G, H_xx, H_xu, H_uu, linear_x, linear_u, forcing, final_hessian, final_linear)


def dense_solution(parts, initial):
    """Solves the KKT system of min sum 1/2 z'Hz + q'z s.t. x_{k+1} = F x + G u + f for one column."""
    F, G, H_xx, H_xu, H_uu, linear_x, linear_u, forcing, final_hessian, final_linear = parts
    horizon, n, m = G.shape
    size = horizon * (n + m) + n  # x_0, u_0, x_1, u_1, ..., x_N
    index_x = [k * (n + m) for k in range(horizon + 1)]
    index_u = [k * (n + m) + n for k in range(horizon)]
    constraints = n * (horizon + 1)
    K = np.zeros((size + constraints, size + constraints))
    rhs = np.zeros(size + constraints)
    for k in range(horizon):
        x, u = slice(index_x[k], index_x[k] + n), slice(index_u[k], index_u[k] + m)
        K[x, x] += H_xx[k]
        K[x, u] += H_xu[k]
        K[u, x] += H_xu[k].T
        K[u, u] += H_uu[k]
        rhs[x] -= linear_x[k]
        rhs[u] -= linear_u[k]
    last = slice(index_x[horizon], index_x[horizon] + n)
    K[last, last] += final_hessian
    rhs[last] -= final_linear
    row = size
    K[row : row + n, index_x[0] : index_x[0] + n] = np.eye(n)
    rhs[row : row + n] = initial
    for k in range(horizon):
        r = slice(size + n * (k + 1), size + n * (k + 2))
        K[r, index_x[k + 1] : index_x[k + 1] + n] = -np.eye(n)
        K[r, index_x[k] : index_x[k] + n] = F[k]
        K[r, index_u[k] : index_u[k] + m] = G[k]
        rhs[r] = -forcing[k]
    K[:size, size:] = K[size:, :size].T
    z = np.linalg.solve(K, rhs)
    states = np.array([z[i : i + n] for i in index_x])
    controls = np.array([z[i : i + m] for i in index_u])
    # The multipliers of x_0 = initial and of x_{k+1} = F x_k + G u_k + f_k (rows -I, F, G): the
    # latter are the costates lambda_{k+1}, the former -lambda_0.
    multipliers = z[size:].reshape(horizon + 1, n)
    costates = np.concatenate([-multipliers[:1], multipliers[1:]])
    return states, controls, costates


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_column_matches_the_dense_kkt_solution(seed):
    rng = np.random.default_rng(seed)
    problem, parts = random_problem(rng)
    policy = backward_pass(problem)
    assert policy is not None
    n, c = problem.final_hessian.shape[0], problem.linear.shape[2]
    initial = rng.normal(size=(n, c))
    X, U = forward_pass(problem.dynamics, policy.gains, policy.feedforward, problem.forcing, initial)
    for column in range(c):
        F, G, H_xx, H_xu, H_uu, linear_x, linear_u, forcing, final_hessian, final_linear = parts
        single = (
            F, G, H_xx, H_xu, H_uu, linear_x[:, :, column], linear_u[:, :, column],
            forcing[:, :, column], final_hessian, final_linear[:, column],
        )  # fmt: skip
        states, controls, costates = dense_solution(single, initial[:, column])
        np.testing.assert_allclose(X[:, :, column], states, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(U[:, :, column], controls, rtol=1e-9, atol=1e-10)
        # Along the solution, each column's value gradient S_k x_k + L_k is the costate lambda_k
        # (the KKT multiplier of the dynamics), at every stage k = 0 .. N.
        gradients = np.einsum("kij,kj->ki", policy.values[:, :, :n], X[:, :, column])
        gradients += policy.values[:, :, n + column]
        np.testing.assert_allclose(gradients, costates, rtol=1e-9, atol=1e-10)
    assert policy.values.shape == (problem.sizes[0] + 1, n, n + c)


def test_indefinite_control_hessian_is_reported_and_regularisation_restores_it():
    rng = np.random.default_rng(3)
    problem, _ = random_problem(rng)
    m = problem.sizes[2]
    problem.hessian[2, :m, :m] = -50.0 * np.eye(m)
    assert backward_pass(problem) is None
    assert backward_pass(problem, regularisation=1e4) is not None


def test_stop_index_truncates_the_forward_pass():
    rng = np.random.default_rng(4)
    problem, _ = random_problem(rng)
    policy = backward_pass(problem)
    n, c = problem.final_hessian.shape[0], problem.linear.shape[2]
    initial = np.zeros((n, c))
    full = forward_pass(problem.dynamics, policy.gains, policy.feedforward, problem.forcing, initial)
    part = forward_pass(problem.dynamics, policy.gains, policy.feedforward, problem.forcing, initial, 2)
    np.testing.assert_array_equal(part[0], full[0][:3])
    np.testing.assert_array_equal(part[1], full[1][:2])
    empty = forward_pass(problem.dynamics, policy.gains, policy.feedforward, problem.forcing, initial, 0)
    assert empty[0].shape == (1, n, c) and empty[1].shape[0] == 0
    horizon = problem.dynamics.shape[0]
    for stop in (-1, horizon + 1):
        with pytest.raises(ValueError, match="stop_index"):
            forward_pass(problem.dynamics, policy.gains, policy.feedforward, problem.forcing, initial, stop)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_optimal_value_from_the_value_functions_equals_the_dense_solutions_objective(seed):
    """The line search's full-step model without a rollout (oip_drake.ocp._lq_optimal_value):
    sum_k L_{k+1}' f_k + f_k' S_{k+1} f_k / 2 - k_k' Q_uu k_k / 2 is the LQ problem's optimal
    value from x_0 = 0, here against the objective at the dense KKT solution."""
    from oip_drake.ocp import _lq_optimal_value

    rng = np.random.default_rng(seed)
    problem, parts = random_problem(rng, columns=1)
    policy = backward_pass(problem)
    F, G, H_xx, H_xu, H_uu, linear_x, linear_u, forcing, final_hessian, final_linear = parts
    single = (
        F, G, H_xx, H_xu, H_uu, linear_x[:, :, 0], linear_u[:, :, 0], forcing[:, :, 0], final_hessian,
        final_linear[:, 0],
    )  # fmt: skip
    n = final_hessian.shape[0]
    states, controls, _ = dense_solution(single, np.zeros(n))
    objective = final_linear[:, 0] @ states[-1] + 0.5 * states[-1] @ final_hessian @ states[-1]
    for k in range(G.shape[0]):
        x, u = states[k], controls[k]
        objective += 0.5 * (x @ H_xx[k] @ x + 2 * x @ H_xu[k] @ u + u @ H_uu[k] @ u)
        objective += linear_x[k, :, 0] @ x + linear_u[k, :, 0] @ u
    assert _lq_optimal_value(problem, policy) == pytest.approx(objective, rel=1e-10, abs=1e-12)
