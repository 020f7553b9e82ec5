"""MathematicalProgramOCPSolver (SNOPT / IPOPT) against the Newton solver, and first-order checks."""

from __future__ import annotations

import numpy as np
import pytest

from oip_drake.models import get_model
from oip_drake.ocp import NewtonOCPSolver, NewtonOptions
from oip_drake.ocp_program import MathematicalProgramOCPSolver

DT = 0.15
HORIZON = 20


def quadrotor_problem():
    model = get_model("quadrotor")
    theta = model.default_theta().copy()
    theta[11:14] = (2.0, 10.0, 1.0)
    return model, theta, model.default_initial_state()


def point_mass_problem():
    model = get_model("point-mass")
    return model, model.default_theta(), model.default_initial_state()


PROBLEMS = {"quadrotor": quadrotor_problem, "point-mass": point_mass_problem}


@pytest.fixture(scope="module", params=sorted(PROBLEMS))
def solved(request):
    """(model, theta, x0, Newton solution, SNOPT solution) at N = 20."""
    model, theta, x0 = PROBLEMS[request.param]()
    newton = NewtonOCPSolver(model, DT, options=NewtonOptions(gradient_tolerance=1e-10))
    snopt = MathematicalProgramOCPSolver(model, DT, solver="snopt")
    return model, theta, x0, newton, newton.solve(theta, x0, HORIZON), snopt.solve(theta, x0, HORIZON)


def first_order_residuals(model, derivatives, theta, x0, states, controls):
    """(max |l_u + G' lambda_{k+1}|, max dynamics residual, costates), computed from scratch.

    The costates come from the adjoint recursion lambda_N = h_x, lambda_k = l_x + F' lambda_{k+1};
    the dynamics residual uses the model's own (float) discrete dynamics, not the compiled step.
    """
    N = controls.shape[0]
    fo = derivatives.first_order(states[:-1], controls, theta)
    _, h_x, _, _ = derivatives.final(states[-1], theta)
    lam = np.empty((N + 1, model.state_size))
    lam[N] = h_x
    for k in range(N - 1, -1, -1):
        lam[k] = fo.l_x[k] + fo.F[k].T @ lam[k + 1]
    gradient = np.array([fo.l_u[k] + fo.G[k].T @ lam[k + 1] for k in range(N)])
    residual = max(np.max(np.abs(states[0] - x0)), 0.0)
    for k in range(N):
        step = np.asarray(model.discrete_dynamics(states[k], controls[k], theta, DT), dtype=float)
        residual = max(residual, float(np.max(np.abs(states[k + 1] - step))))
    return float(np.max(np.abs(gradient))), residual, lam


def test_newton_and_snopt_agree(solved):
    model, _, _, _, newton_solution, snopt_solution = solved
    assert newton_solution.converged, newton_solution.message
    assert snopt_solution.converged, snopt_solution.message
    difference = np.max(np.abs(snopt_solution.controls - newton_solution.controls))
    assert difference <= 1e-8, f"{model.name}: max |u_snopt - u_newton| = {difference:.3e}"
    assert np.max(np.abs(snopt_solution.states - newton_solution.states)) <= 1e-8
    assert snopt_solution.cost == pytest.approx(newton_solution.cost, rel=1e-9, abs=1e-9)


def test_newton_solution_satisfies_first_order_conditions(solved):
    model, theta, x0, newton, newton_solution, _ = solved
    gradient_norm, residual, lam = first_order_residuals(
        model, newton.derivatives, theta, x0, newton_solution.states, newton_solution.controls
    )
    assert gradient_norm <= 1e-8, f"{model.name}: max |l_u + G' lambda| = {gradient_norm:.3e}"
    assert residual <= 1e-12, f"{model.name}: dynamics residual {residual:.3e}"
    np.testing.assert_allclose(newton_solution.costates, lam, rtol=1e-10, atol=1e-10)


def test_snopt_solution_fields(solved):
    model, theta, x0, newton, _, snopt_solution = solved
    N, n, m = HORIZON, model.state_size, model.input_size
    assert snopt_solution.states.shape == (N + 1, n)
    assert snopt_solution.controls.shape == (N, m)
    assert snopt_solution.feedback_gains.shape == (N, m, n)
    assert not snopt_solution.feedback_gains.any()
    assert snopt_solution.iterations == -1
    gradient_norm, residual, lam = first_order_residuals(
        model, newton.derivatives, theta, x0, snopt_solution.states, snopt_solution.controls
    )
    np.testing.assert_allclose(snopt_solution.costates, lam, rtol=1e-10, atol=1e-10)
    assert snopt_solution.gradient_norm == pytest.approx(gradient_norm, rel=1e-8, abs=1e-14)
    assert gradient_norm <= 1e-6
    assert residual <= 1e-9
    assert "SNOPT" in snopt_solution.message


@pytest.mark.parametrize("name", sorted(PROBLEMS))
def test_ipopt_agrees_with_newton(name):
    model, theta, x0 = PROBLEMS[name]()
    newton_solution = NewtonOCPSolver(model, DT, options=NewtonOptions(gradient_tolerance=1e-10)).solve(
        theta, x0, HORIZON
    )
    ipopt_solution = MathematicalProgramOCPSolver(model, DT, solver="ipopt").solve(theta, x0, HORIZON)
    assert ipopt_solution.converged, ipopt_solution.message
    assert (
        np.max(np.abs(ipopt_solution.controls - newton_solution.controls)) <= 2e-8
    )  # measured 7.6e-9 (quadrotor), 8.7e-11 (point mass)


def test_added_constraint_is_respected():
    """build_program exposes the program, so constrained variants can add to it."""
    model, theta, x0 = point_mass_problem()
    solver = MathematicalProgramOCPSolver(model, DT)
    free = solver.solve(theta, x0, HORIZON)
    bound = 0.5 * float(np.max(np.abs(free.controls)))
    program = solver.build_program(theta, x0, HORIZON)
    program.prog.AddBoundingBoxConstraint(-bound, bound, program.controls.reshape(-1))
    bounded = solver.solve_program(program)
    assert bounded.converged, bounded.message
    assert np.max(np.abs(bounded.controls)) <= bound + 1e-8
    assert bounded.cost > free.cost
    assert bounded.gradient_norm > 1e-3  # the unconstrained first-order measure no longer vanishes


def test_initial_controls_warm_start():
    model, theta, x0 = point_mass_problem()
    solver = MathematicalProgramOCPSolver(model, DT)
    cold = solver.solve(theta, x0, HORIZON)
    warm = solver.solve(theta, x0, HORIZON, initial_controls=cold.controls)
    assert warm.converged
    assert np.max(np.abs(warm.controls - cold.controls)) <= 1e-8


@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        (dict(model="quadrotor"), "model"),
        (dict(model=None), "model"),
        (dict(dt=0.0), "dt"),
        (dict(dt=-0.1), "dt"),
        (dict(dt=float("nan")), "dt"),
        (dict(dt="0.15"), "dt"),
        (dict(solver="cplex"), "solver"),
        (dict(solver=3), "solver"),
        (dict(tolerance=0.0), "tolerance"),
        (dict(tolerance=-1e-8), "tolerance"),
        (dict(tolerance=float("inf")), "tolerance"),
        (dict(solver_options={"tol": [1, 2]}, solver="ipopt"), "solver_options"),
    ],
)
def test_bad_constructor_arguments_raise_value_error(kwargs, argument):
    arguments = dict(model=get_model("point-mass"), dt=DT)
    arguments.update(kwargs)
    with pytest.raises(ValueError, match=rf"^{argument}:"):
        MathematicalProgramOCPSolver(**arguments)


@pytest.mark.parametrize(
    ("call", "argument"),
    [
        (dict(theta=np.ones(3)), "theta"),
        (dict(initial_state=[0.0, np.nan, 0.0, 0.0]), "initial_state"),
        (dict(horizon=0), "horizon"),
        (dict(horizon=2.5), "horizon"),
        (dict(initial_controls=np.zeros((HORIZON, 3))), "initial_controls"),
        (dict(initial_controls=np.full((HORIZON, 2), np.inf)), "initial_controls"),
    ],
)
def test_bad_solve_arguments_raise_value_error(call, argument):
    model, theta, x0 = point_mass_problem()
    arguments = dict(theta=theta, initial_state=x0, horizon=HORIZON)
    arguments.update(call)
    with pytest.raises(ValueError, match=rf"^{argument}:"):
        MathematicalProgramOCPSolver(model, DT).solve(**arguments)
