"""The multiple-shooting Newton solver: infeasible starts, convergence tests, warm starts."""

from dataclasses import replace

import numpy as np
import pytest

from oip_drake.diagrams import simulate
from oip_drake.estimator import ESTIMATOR_SOLVER_OPTIONS
from oip_drake.models import get_model
from oip_drake.ocp import NewtonOCPSolver, NewtonOptions, Policy, next_regularisation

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
        (
            dict(
                initial_policy=Policy(
                    np.zeros((HORIZON, 4)), np.zeros((HORIZON, 13)), np.zeros((HORIZON, 4, 12))
                )
            ),
            "initial_policy: expected gains of shape",
        ),
        (
            dict(
                initial_policy=Policy(
                    np.zeros((HORIZON, 4)), np.zeros((HORIZON - 2, 13)), np.zeros((HORIZON, 4, 13))
                )
            ),
            "initial_policy: expected states of shape",
        ),
        (
            dict(
                initial_policy=Policy(
                    np.zeros((HORIZON + 1, 4)), np.zeros((HORIZON, 13)), np.zeros((HORIZON, 4, 13))
                )
            ),
            "initial_policy: expected controls of shape",
        ),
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
    for ceiling in (0.0, 1e-7, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="short_step_max_regularisation"):
            NewtonOptions(short_step_max_regularisation=ceiling)
    # Settings under which the regularisation would never reach its caps (the solve hung).
    for field, value in [
        ("regularisation_growth", 1.0), ("regularisation_growth", 0.5), ("initial_regularisation", 0.0),
        ("initial_regularisation", -1.0), ("max_regularisation", -1.0), ("max_regularisation", float("inf")),
        ("max_exact_regularisation", float("nan")), ("max_exact_regularisation", float("inf")),
    ]:  # fmt: skip
        with pytest.raises(ValueError, match=field):
            NewtonOptions(**{field: value})


def test_a_converged_guess_gets_its_gains_and_derivatives_from_its_own_costates(problem):
    """A warm start that already meets the tests (0 iterations) with wrong initial_costates:
    the gains, costates and PDP's derivative data equal those of the solution itself (they were
    built from the caller's multipliers: 0.38-4.8 off with zero or 1.1x costates)."""
    model, theta, x0 = problem
    solver = NewtonOCPSolver(model, 0.15)
    solution = solver.solve(theta, x0, HORIZON, parameter_sensitivity=True)
    reference = solver.solve(
        theta, x0, HORIZON, initial_controls=solution.controls, initial_states=solution.states,
        initial_costates=solution.costates, parameter_sensitivity=True,
    )  # fmt: skip
    assert reference.converged and reference.iterations == 0
    for wrong in (np.zeros_like(solution.costates), 1.1 * solution.costates):
        again = solver.solve(
            theta, x0, HORIZON, initial_controls=solution.controls, initial_states=solution.states,
            initial_costates=wrong, parameter_sensitivity=True,
        )  # fmt: skip
        assert again.converged and again.iterations == 0
        np.testing.assert_allclose(again.costates, reference.costates, rtol=0, atol=1e-9)
        np.testing.assert_allclose(again.feedback_gains, reference.feedback_gains, rtol=0, atol=1e-7)
        for field in ("gains", "parameter_feedforward", "value_hessian"):
            np.testing.assert_allclose(
                getattr(again.solution_pass, field), getattr(reference.solution_pass, field),
                rtol=0, atol=1e-7, err_msg=field,
            )  # fmt: skip


def test_the_gradient_norm_of_an_unfinished_solve_is_not_a_stale_one(problem):
    """Stopped by the iteration cap where the backward pass fails (a Q_uu not positive
    definite far from the solution), the solve reported the gradient of its first iterate."""
    model, theta, x0 = problem
    reports = set()
    for cap in (1, 4, 8):
        solution = NewtonOCPSolver(model, 0.15, NewtonOptions(max_iterations=cap)).solve(
            theta, x0 + 0.5, 80, initial_controls=np.zeros((80, 4))
        )
        assert not solution.converged
        reports.add(solution.gradient_norm)
    assert len(reports) == 3 or reports == {float("inf")}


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
    Gauss-Newton steps crawl (step size 0.001; 166 iterations from "hold", 573 from "line")."""
    from oip_drake.bench import r3_theta_at

    model = get_model("quadrotor")
    theta, x0 = r3_theta_at(105)
    controls = np.tile(model.nominal_input(theta), (120, 1))
    fast = NewtonOCPSolver(model, 0.15).solve(theta, x0, 120, initial_controls=controls)
    slow = NewtonOCPSolver(model, 0.15, NewtonOptions(max_iterations=1000, short_step=0.0)).solve(
        theta, x0, 120, initial_controls=controls
    )
    assert fast.converged and slow.converged
    assert fast.iterations <= 25 < slow.iterations, (fast.iterations, slow.iterations)
    np.testing.assert_allclose(fast.controls, slow.controls, atol=1e-7)


def _noise_study_trial(index: int):
    """The scenario of the noise study's trial ``index`` at normal 0.5 with OCIL (base seed 0)."""
    from oip_drake.experiments.base import TrialSpec
    from oip_drake.experiments.registry import get_experiment

    return get_experiment("noise").scenario(TrialSpec("noise", "normal-0.5/ocil", index, 0))


def test_the_short_step_rule_stops_raising_the_regularisation_at_its_ceiling(monkeypatch):
    """The noise study's trial 43 at normal 0.5 (OCIL, T = 80): from its noisy first observation
    the estimator's cold solves made steps of 0.001 that the short-step rule answered by raising
    the regularisation without bound (to 1e50), until both state guesses stopped with no descent
    step and, the window never moving, every update of the trial was skipped. With the ceiling
    (and the reset to 0 of a regularisation that reached it) every update is made. (The reset
    is for trial 63, whose first solves gave up with a ceiling of 1 alone; measured.) The
    start-state hypotheses are off: the rule is checked from the observed attitude alone."""
    from oip_drake.models.quadrotor import Quadrotor

    monkeypatch.setattr(Quadrotor, "start_state_hypotheses", lambda self, x, covariance, measured: [])
    scenario = _noise_study_trial(43)
    ceiling = simulate(scenario, solver_options=ESTIMATOR_SOLVER_OPTIONS)
    assert all(status == "updated" for status in ceiling.status[1:])
    unbounded = replace(ESTIMATOR_SOLVER_OPTIONS, short_step_max_regularisation=1e300)
    no_ceiling = simulate(scenario, solver_options=unbounded)
    assert no_ceiling.status[1] == "skipped-solver-failure"


@pytest.mark.parametrize("guess", ["line", "hold"])
def test_a_short_step_at_the_ceiling_resets_the_regularisation(guess):
    """The first OCP of the noise study's trial 63 at normal 0.5 (OCIL, N = 80, from the
    normalised noisy first observation and the initial guess): with a ceiling of 1 alone, the
    steps stayed at 0.001 with the regularisation at 1 and both cold state guesses stopped with
    no descent step (29 and 47 iterations, measured); resetting the regularisation to 0 after a
    short step at the ceiling lets both converge."""
    scenario = _noise_study_trial(63)
    first = simulate(replace(scenario, horizon=2))
    model = get_model("quadrotor")
    theta = np.asarray(first.theta[0])
    start = model.normalised_state(np.asarray(first.observation[0]))
    options = replace(ESTIMATOR_SOLVER_OPTIONS, cold_state_guess=guess)
    solution = NewtonOCPSolver(model, 0.15, options).solve(theta, start, 80)
    assert solution.converged, solution.message


def test_the_regularisation_rule_step_by_step():
    """The rule between Newton iterations, on a scripted sequence of accepted steps (step size,
    regularisation it was accepted at) -> next regularisation; defaults: short step 0.2,
    ceiling 1, growth 10, initial 1e-6."""
    options = NewtonOptions()
    script = [
        ((1.0, 0.0), 0.0),  # a full step: undamped next
        ((0.5, 1e-3), 1e-4),  # a partial step: damping lowered
        ((0.5, 1e-6), 0.0),  # ... down to the initial value, then off
        ((0.1, 0.0), 1e-6),  # a short step raises it from 0 to the initial value ...
        ((0.1, 1e-2), 0.1),  # ... and by the growth factor
        ((0.01, 0.5), 1.0),  # ... at most to the ceiling
        ((0.01, 1.0), 0.0),  # a short step at the ceiling: damping did not help, reset
        ((0.001, 1e4), 0.0),  # ... also above it (the line search may have raised it)
        ((1.0, 1e4), 0.0),
    ]
    for (step_size, regularisation), expected in script:
        assert next_regularisation(step_size, regularisation, options) == pytest.approx(expected, abs=0.0), (
            step_size,
            regularisation,
        )
    no_rule = NewtonOptions(short_step=0.0)
    assert next_regularisation(0.001, 1e-2, no_rule) == pytest.approx(1e-3)
    assert next_regularisation(0.001, 1.0, NewtonOptions(short_step_max_regularisation=100.0)) == 10.0


@pytest.mark.parametrize("name", ["r2", "r4"])
def test_warm_solves_close_gaps_below_the_tolerance_instead_of_stalling(name):
    """R2 and R4 (the goal's random walk): every warm solve converges in at most 2 iterations.
    Before the line search's model counted gaps below the feasibility tolerance, the warm solves
    at R2's k = 57-59 and R4's k = 81 started with gaps of 8e-10, every step's cost rose by
    ~3e-8 against a predicted -2e-11, so each was rejected and the update was retried cold
    (4 iterations; on the timing study's trials the line search took 0.001 steps for 40
    iterations instead)."""
    from oip_drake.scenarios import reference_scenario

    run = simulate(reference_scenario(name))
    assert max(run.solver_iterations[1:]) <= 2, run.solver_iterations
    assert set(run.status[1:]) == {"updated"}
