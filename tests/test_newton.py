"""The multiple-shooting Newton solver: infeasible starts, convergence tests, warm starts."""

import numpy as np
import pytest

from oip_drake.models import get_model
from oip_drake.ocp import NewtonOCPSolver, NewtonOptions

TIGHT = NewtonOptions(gradient_tolerance=1e-11, max_iterations=100)
HORIZON = 30


@pytest.fixture(scope="module")
def problem():
    model = get_model("quadrotor")
    theta = model.default_theta()
    theta[11:14] = (2.0, 10.0, 1.0)
    x0 = model.default_initial_state()
    x0[3:6] = (0.2, -0.1, 0.3)
    return model, theta, x0


def test_infeasible_state_guesses_reach_the_solution_of_a_feasible_start(problem):
    model, theta, x0 = problem
    rollout = NewtonOCPSolver(
        model, 0.15, NewtonOptions(gradient_tolerance=1e-11, cold_state_guess="rollout")
    )
    reference = rollout.solve(theta, x0, HORIZON)
    assert reference.converged, reference.message
    solver = NewtonOCPSolver(model, 0.15, TIGHT)
    hover = np.tile(model.nominal_input(theta), (HORIZON, 1))
    line = x0 + np.linspace(0.0, 1.0, HORIZON + 1)[:, None] * (theta[11:24] - x0)
    perturbed = reference.states + np.random.default_rng(0).normal(0.0, 0.3, reference.states.shape)
    guesses = {
        "hold": dict(initial_controls=hover),
        "line": dict(initial_controls=hover, initial_states=line),
        "perturbed": dict(initial_controls=reference.controls, initial_states=perturbed),
    }
    for name, guess in guesses.items():
        solution = solver.solve(theta, x0, HORIZON, **guess)
        assert solution.converged, (name, solution.message)
        assert solution.gap_norm <= 1e-9, name
        np.testing.assert_allclose(solution.controls, reference.controls, rtol=0, atol=1e-8, err_msg=name)
        np.testing.assert_allclose(solution.states, reference.states, rtol=0, atol=1e-8, err_msg=name)


def test_convergence_needs_closed_gaps(problem):
    """An iteration cap hit while gaps remain returns an unconverged iterate that says so."""
    model, theta, x0 = problem
    solver = NewtonOCPSolver(model, 0.15, NewtonOptions(max_iterations=1))
    line = x0 + np.linspace(0.0, 1.0, HORIZON + 1)[:, None] * (theta[11:24] - x0)
    hover = np.tile(model.nominal_input(theta), (HORIZON, 1))
    solution = solver.solve(theta, x0, HORIZON, initial_controls=hover, initial_states=line)
    assert not solution.converged and solution.iterations == 1
    assert np.isfinite(solution.states).all()


def test_warm_start_from_a_shifted_solution_with_a_new_start_state(problem):
    """The estimator's warm start: the previous solution, one stage dropped, a new first state."""
    model, theta, x0 = problem
    solver = NewtonOCPSolver(model, 0.15, TIGHT)
    previous = solver.solve(theta, x0, HORIZON)
    start = previous.states[1] + 0.05
    warm = solver.solve(
        theta, start, HORIZON - 1, initial_controls=previous.controls[1:],
        initial_states=previous.states[1:], initial_costates=previous.costates[1:],
    )  # fmt: skip
    cold = solver.solve(theta, start, HORIZON - 1)
    assert warm.converged and cold.converged
    assert warm.iterations < cold.iterations
    np.testing.assert_allclose(warm.controls, cold.controls, rtol=0, atol=1e-8)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(initial_states=np.zeros((HORIZON + 1, 13))), "initial_states: expected initial_controls"),
        (dict(initial_controls=np.zeros((HORIZON, 4)), initial_states=np.zeros((3, 13))), "initial_states"),
        (dict(initial_costates=np.zeros((2, 13))), "initial_costates"),
        (dict(initial_costates=np.full((HORIZON + 1, 13), np.nan)), "initial_costates"),
    ],
)
def test_bad_guesses_are_rejected(problem, kwargs, field):
    model, theta, x0 = problem
    with pytest.raises(ValueError, match=field):
        NewtonOCPSolver(model, 0.15).solve(theta, x0, HORIZON, **kwargs)


def test_bad_options_are_rejected():
    with pytest.raises(ValueError, match="feasibility_tolerance"):
        NewtonOptions(feasibility_tolerance=0.0)
    with pytest.raises(ValueError, match="cold_state_guess"):
        NewtonOptions(cold_state_guess="zeros")
    with pytest.raises(ValueError, match="short_step"):
        NewtonOptions(short_step=1.5)


@pytest.mark.parametrize("sigma", [0.2, 0.5])
def test_every_cold_state_guess_reaches_the_same_solution_from_a_noisy_start(sigma):
    """N = 100 from hover plus noise on all 13 entries (quaternion not renormalised), as the
    bench's cold solves (another seed). Measured iterations (hold, line): 23, 8 at sigma 0.2 and
    44, 16 at 0.5; the line guess is the default."""
    model = get_model("quadrotor")
    theta = model.theta_with_goal(model.default_theta(), model.goal_from_position((2, 10, 1)))
    x0 = model.default_initial_state() + np.random.default_rng(11).normal(0.0, sigma, 13)
    solutions = {
        guess: NewtonOCPSolver(model, 0.15, NewtonOptions(max_iterations=200, cold_state_guess=guess)).solve(
            theta, x0, 100
        )
        for guess in ("hold", "line")
    }
    assert all(solution.converged for solution in solutions.values())
    np.testing.assert_allclose(solutions["line"].controls, solutions["hold"].controls, atol=1e-7)
    np.testing.assert_allclose(solutions["line"].states, solutions["hold"].states, atol=1e-7)
    assert solutions["line"].iterations <= 25
    assert NewtonOptions().cold_state_guess == "line"


def test_the_stiff_r3_problem_at_k_105_converges_within_25_iterations_to_the_same_solution():
    """R3's OCP at k = 105 (estimated inertia Jy 0.0086, N = 120): without the short-step rule the
    Gauss-Newton steps crawl (step size 0.001; 166 iterations from "hold", 247 from "line")."""
    from oip_drake.bench import r3_theta_at

    model = get_model("quadrotor")
    theta, x0 = r3_theta_at(105)
    controls = np.tile(model.nominal_input(theta), (120, 1))
    fast = NewtonOCPSolver(model, 0.15).solve(theta, x0, 120, initial_controls=controls)
    slow = NewtonOCPSolver(model, 0.15, NewtonOptions(max_iterations=300, short_step=0.0)).solve(
        theta, x0, 120, initial_controls=controls
    )
    assert fast.converged and slow.converged
    assert fast.iterations <= 25 < slow.iterations, (fast.iterations, slow.iterations)
    np.testing.assert_allclose(fast.controls, slow.controls, atol=1e-7)
