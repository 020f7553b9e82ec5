"""The whole pipeline against the reference code's numbers (docs/reproduction.md) and convergence."""

from dataclasses import replace

import numpy as np
import pytest
from conftest import R2_SCHEDULE, R3_SCHEDULE, default_guess, goal_errors

from oip_drake.agent import simulate_agent
from oip_drake.estimator import (
    DEFAULT_GOAL_RANDOM_WALK,
    FilterSettings,
    ShiftingHorizonEstimator,
    window_shifts,
)

R2_REFERENCE = {10: 70.4, 19: 11.3, 20: 78.0, 49: 1.98, 59: 0.934, 60: 26.4, 79: 2.16, 99: 0.101}
R4_REFERENCE = {49: 0.80, 79: 1.62, 100: 4.27, 119: 0.54}


def run(model, states, horizon, memory, convention, settings=None, theta0=None, start_state="estimated"):
    estimator = ShiftingHorizonEstimator(
        model, dt=0.15, horizon=horizon, memory=memory,
        initial_theta=default_guess(model) if theta0 is None else theta0,
        filter_settings=settings or FilterSettings.from_scalars(model), residual_convention=convention,
        start_state=start_state,
    )  # fmt: skip
    return [estimator.update(states[k]) for k in range(horizon)]


def test_r2_reference_convention_reproduces_reference_code(quadrotor, r2_states):
    reports = run(quadrotor, r2_states, 100, 10, "reference-code")
    err13, err3 = goal_errors(quadrotor, reports, R2_SCHEDULE)
    for step, expected in R2_REFERENCE.items():
        assert abs(err13[step] - expected) / expected < 0.01, (step, err13[step], expected)
    assert abs(err3[99] - 0.0514) / 0.0514 < 0.01
    np.testing.assert_allclose(reports[99].goal[:3], (9.959, 9.914, 0.795), atol=1e-3)
    assert all(r.status == "updated" for r in reports[1:])


def test_r4_reproduces_reference_code(quadrotor, r3_states):
    reports = run(quadrotor, r3_states, 120, 10, "reference-code")
    err13, _ = goal_errors(quadrotor, reports, R3_SCHEDULE)
    for step, expected in R4_REFERENCE.items():
        assert abs(err13[step] - expected) / expected < 0.01, (step, err13[step], expected)


def test_r3_full_horizon_matches_reference_until_the_ocp_turns_stiff(quadrotor, r3_states):
    """OCIL (memory None): the reference code's numbers at k = 49, 79, 100."""
    reports = run(quadrotor, r3_states, 120, None, "reference-code")[:101]
    err13, _ = goal_errors(quadrotor, reports, R3_SCHEDULE)
    for step, expected in {49: 5.98, 79: 6.61, 100: 36.7}.items():
        assert abs(err13[step] - expected) / expected < 0.01, (step, err13[step], expected)


def test_r2_paper_convention_converges_on_each_goal(quadrotor, r2_states):
    reports = run(quadrotor, r2_states, 100, 10, "paper", start_state="observed")
    _, err3 = goal_errors(quadrotor, reports, R2_SCHEDULE)
    # Each goal segment (k = 1-19, 20-59, 60-99) ends with at most a quarter of its starting error
    # (measured: 105 -> 25.2, 80.1 -> 3.79, 34.8 -> 0.001), and the last goal is found within 5 cm.
    for first, last in ((1, 19), (20, 59), (60, 99)):
        assert err3[last] < 0.25 * err3[first], (first, last, err3[first], err3[last])
    assert err3[99] < 0.05**2, err3[99]
    assert all(np.isfinite(r.theta).all() for r in reports)


def test_point_mass_estimator_converges_from_wrong_guess(point_mass):
    model = point_mass
    horizon = 40
    schedule = [(0, (3.0, -2.0))]
    states, _ = simulate_agent(model, 0.1, horizon, model.default_theta(), schedule)
    theta0 = model.default_theta().copy()
    theta0[:5] *= (1.3, 0.7, 1.2, 0.8, 1.25)
    theta0[model.parameter_layout.goal_slice] = (-1.0, 1.0, 0.0, 0.0)
    settings = FilterSettings.from_scalars(model, P0=1e-3, P0_goal_position=10.0, R=1e-6)
    estimator = ShiftingHorizonEstimator(
        model, dt=0.1, horizon=horizon, memory=10, initial_theta=theta0, filter_settings=settings
    )
    reports = [estimator.update(states[k]) for k in range(horizon)]
    final_error = np.linalg.norm(reports[-1].goal[:2] - np.array([3.0, -2.0]))
    initial_error = np.linalg.norm(theta0[5:7] - np.array([3.0, -2.0]))
    assert final_error < 0.05 * initial_error, final_error


def test_from_scalars_places_the_goal_walk_on_the_goals_position_entries(quadrotor):
    """Q_goal_position replaces Q on the goal's position entries, as P0_goal_position does P0;
    no Q at all gives no process covariance, and Q alone Q I as before."""
    positions = [quadrotor.parameter_layout.goal_slice.start + i for i in quadrotor.goal_position_indices]
    walk = FilterSettings.from_scalars(quadrotor, Q_goal_position=1e-3).process_covariance
    expected = np.zeros(quadrotor.parameter_size)
    expected[positions] = 1e-3
    np.testing.assert_array_equal(walk, np.diag(expected))
    both = FilterSettings.from_scalars(quadrotor, Q=1e-6, Q_goal_position=1e-3).process_covariance
    assert both[positions[0], positions[0]] == 1e-3 and both[0, 0] == 1e-6
    assert FilterSettings.from_scalars(quadrotor).process_covariance is None
    assert FilterSettings.from_scalars(quadrotor, Q=0.0, Q_goal_position=0.0).process_covariance is None
    np.testing.assert_array_equal(
        FilterSettings.from_scalars(quadrotor, Q=1e-6).process_covariance,
        1e-6 * np.eye(quadrotor.parameter_size),
    )
    with pytest.raises(ValueError, match=r"Q_goal_position: expected a number >= 0, got -1"):
        FilterSettings.from_scalars(quadrotor, Q_goal_position=-1)
    noisy = FilterSettings.from_noise(quadrotor, 0.05, Q_goal_position=1e-3).process_covariance
    np.testing.assert_array_equal(noisy, walk)


def test_the_default_goal_walk_acts_where_the_window_shifts_and_the_start_state_is_estimated(
    quadrotor, r2_states
):
    """goal_random_walk None adds DEFAULT_GOAL_RANDOM_WALK to Q on the goal's position entries
    for a shifting window with an estimated start state, and nothing for the full horizon, the
    observed start state or the reference-code convention; an explicit Q_goal_position (or
    goal_random_walk) replaces it. The default run is bit-identical to the explicit walk."""
    positions = quadrotor.goal_position_parameter_indices
    default = FilterSettings.from_scalars(quadrotor)
    assert default.goal_random_walk is None and default.process_covariance is None

    def process(settings, memory=10, convention="paper", start_state="estimated", adaptive=False):
        estimator = r2_estimator(
            quadrotor, settings, memory="adaptive" if adaptive else memory,
            residual_convention=convention, start_state=start_state,
        )  # fmt: skip
        return estimator.filter_settings.goal_random_walk, estimator.process_covariance

    walk = np.zeros(quadrotor.parameter_size)
    walk[positions] = DEFAULT_GOAL_RANDOM_WALK
    for shifting in (dict(memory=10), dict(adaptive=True)):
        resolved, matrix = process(default, **shifting)
        assert resolved == DEFAULT_GOAL_RANDOM_WALK == 1e-4
        np.testing.assert_array_equal(matrix, np.diag(walk))
    for constant in (dict(memory=None), dict(memory=99), dict(start_state="observed"),
                     dict(convention="reference-code")):  # fmt: skip
        assert process(default, **constant) == (0.0, None), constant
    # A Q elsewhere: the walk adds to it.
    _, matrix = process(FilterSettings.from_scalars(quadrotor, Q=1e-6))
    np.testing.assert_allclose(np.diag(matrix), 1e-6 + walk, rtol=1e-15)
    # Explicit values replace the default, also with the full horizon.
    explicit = FilterSettings.from_scalars(quadrotor, Q_goal_position=1e-4)
    assert explicit.goal_random_walk == 0.0
    np.testing.assert_array_equal(process(explicit, memory=None)[1], np.diag(walk))
    assert process(FilterSettings.from_scalars(quadrotor, Q_goal_position=0.0)) == (0.0, None)
    np.testing.assert_array_equal(
        process(replace(default, goal_random_walk=1e-3), memory=None)[1], np.diag(10 * walk)
    )
    with pytest.raises(ValueError, match=r"goal_random_walk: expected None or a non-negative number, got -1"):
        process(replace(default, goal_random_walk=-1))
    for bad in (True, np.nan, np.inf, "1e-4"):
        with pytest.raises(ValueError, match=r"goal_random_walk: expected None or a non-negative number"):
            process(replace(default, goal_random_walk=bad))
    assert window_shifts("adaptive", 100) and window_shifts(10, 100) and not window_shifts(None, 100)
    # The runs: the default equals the explicit walk to the bit.
    runs = [r2_estimator(quadrotor, settings) for settings in (default, explicit)]
    for k in range(30):
        first, second = (estimator.update(r2_states[k]) for estimator in runs)
        np.testing.assert_array_equal(first.theta, second.theta)
        np.testing.assert_array_equal(first.covariance, second.covariance)


def test_a_model_without_goal_positions_has_no_goal_walk(point_mass):
    """The default resolves to 0 for a model whose goal has no position entries (nothing to
    walk), and an explicit walk is refused with the reason."""

    class NoGoalPositions(type(point_mass)):
        name = "no-goal-positions"
        goal_position_indices = ()
        position_state_indices = ()
        velocity_state_indices = ()

    model = NoGoalPositions()
    settings = FilterSettings.from_scalars(model)
    arguments = dict(dt=0.1, horizon=20, memory=5, initial_theta=model.default_theta())
    estimator = ShiftingHorizonEstimator(model, filter_settings=settings, **arguments)
    assert estimator.filter_settings.goal_random_walk == 0.0 and estimator.process_covariance is None
    with pytest.raises(ValueError, match=r"model 'no-goal-positions' has no goal position entries"):
        ShiftingHorizonEstimator(model, filter_settings=replace(settings, goal_random_walk=1e-3), **arguments)


def r2_estimator(model, settings, memory=10, **options):
    """The estimator of the R2 tests (dt 0.15, T = 100) with ``options`` as keyword arguments."""
    return ShiftingHorizonEstimator(
        model, dt=0.15, horizon=100, memory=memory, initial_theta=default_guess(model),
        filter_settings=settings, **options,
    )  # fmt: skip


def test_report_contents_and_window(quadrotor, r2_states):
    settings = FilterSettings.from_scalars(quadrotor)
    estimator = r2_estimator(quadrotor, settings, start_state="observed")
    estimated = r2_estimator(quadrotor, settings)
    first = estimator.update(r2_states[0])
    estimated.update(r2_states[0])
    assert first.status == "initial" and first.skipped
    for k in range(1, 15):
        report = estimator.update(r2_states[k])
        estimated_report = estimated.update(r2_states[k])
    assert report.step == 14 and report.window_start == 4 and report.prediction_index == 10
    assert report.predicted_states.shape == (100 - 4 + 1, 13)
    np.testing.assert_array_equal(report.predicted_states[0], r2_states[4])
    # The estimated start state follows the (noise-free) agent closely.
    assert np.abs(estimated_report.predicted_states[0] - r2_states[4]).max() < 1e-2
    assert estimated_report.state_estimate.shape == (13,) and estimated_report.start_state.shape == (13,)
    assert set(report.timings) == {"ocp", "pdp", "filter", "total"}
    assert report.timings["total"] >= report.timings["ocp"] > 0
    assert report.covariance.shape == (24, 24) and report.solver_iterations >= 1
    assert estimator.window(5) == (0, 5)
    reference = r2_estimator(quadrotor, settings, residual_convention="reference-code")
    assert reference.window(10) == (0, 10) and reference.window(11) == (0, 10)
    assert reference.window(30) == (19, 10)
    ocil = r2_estimator(quadrotor, settings, memory=None)
    assert ocil.window(50) == (0, 50)


def test_advance_is_pure(quadrotor, r2_states):
    settings = FilterSettings.from_scalars(quadrotor)
    estimator = r2_estimator(quadrotor, settings)
    state = estimator.initial_state()
    for k in range(4):
        state, _ = estimator.advance(state, r2_states[k])
    snapshot = (state.theta.copy(), state.covariance.copy(), state.step)
    a, report_a = estimator.advance(state, r2_states[4])
    b, report_b = estimator.advance(state, r2_states[4])
    np.testing.assert_array_equal(report_a.theta, report_b.theta)
    np.testing.assert_array_equal(state.theta, snapshot[0])
    np.testing.assert_array_equal(state.covariance, snapshot[1])
    assert state.step == snapshot[2] and a.step == b.step == 4


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(dt=0.0), "dt"),
        (dict(horizon=1), "horizon"),
        (dict(memory=0), "memory"),
        (dict(residual_convention="late"), "residual_convention"),
        (dict(initial_theta=np.zeros(3)), "initial_theta"),
    ],
)
def test_constructor_rejects_bad_arguments(quadrotor, kwargs, field):
    arguments = dict(
        model=quadrotor, dt=0.15, horizon=100, memory=10, initial_theta=default_guess(quadrotor),
        filter_settings=FilterSettings.from_scalars(quadrotor),
    )  # fmt: skip
    arguments.update(kwargs)
    with pytest.raises(ValueError, match=field):
        ShiftingHorizonEstimator(**arguments)


@pytest.mark.parametrize(
    "P0, R, message",
    [(-np.eye(24), np.eye(13), "P0"), (np.eye(24), np.zeros((13, 13)), "R")],
    ids=["P0 indefinite", "R singular"],
)
def test_bad_filter_matrices_are_rejected(quadrotor, P0, R, message):
    bad = FilterSettings(initial_covariance=P0, measurement_covariance=R)
    with pytest.raises(ValueError, match=message):
        ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=100, memory=10, initial_theta=default_guess(quadrotor),
            filter_settings=bad,
        )  # fmt: skip


def test_a_solve_that_failed_is_not_repeated_from_the_same_inputs(quadrotor, r2_states, monkeypatch):
    """OCIL with a solver capped at two warm iterations (and the absolute floor alone) fails
    after R2's first switch; after a failure its window, theta and start state do not move, so
    the next update would solve the same problem from the same guess. Skipping that solve
    changes nothing but the work: every report's status, theta and covariance equal those of an
    estimator that solves it again."""
    import oip_drake.estimator as core
    from oip_drake.ocp import NewtonOCPSolver, NewtonOptions

    solves = []
    solve = NewtonOCPSolver.solve

    def counting(self, *args, **kwargs):
        solutions = solve(self, *args, **kwargs)
        solves.append(solutions.converged)
        return solutions

    monkeypatch.setattr(NewtonOCPSolver, "solve", counting)

    def run_ocil():
        estimator = ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=40, memory=None, initial_theta=default_guess(quadrotor),
            filter_settings=FilterSettings.from_scalars(quadrotor, relative_floor=0.0),
            solver_options=NewtonOptions(max_iterations=3, warm_max_iterations=2),
        )  # fmt: skip
        solves.clear()
        reports = [estimator.update(r2_states[k]) for k in range(40)]
        return reports, list(solves)

    skipping, skipping_solves = run_ocil()
    monkeypatch.setattr(core, "_same_problem", lambda problem, failed: False)
    solving, solving_solves = run_ocil()
    failures = sum(r.status == core.STATUS_SKIPPED_SOLVER for r in solving)
    updated = sum(r.status == core.STATUS_UPDATED for r in solving)
    assert failures >= 5 and updated >= 5 and [r.status for r in skipping] == [r.status for r in solving]
    for a, b in zip(skipping, solving, strict=True):
        assert np.array_equal(a.theta, b.theta) and np.array_equal(a.covariance, b.covariance), a.step
    # Of the failures in a row the first two solve (the first also retries, the second starts
    # from the re-anchored start state); the others repeat the second's inputs.
    assert len(skipping_solves) == len(solving_solves) - (failures - 2)
    assert solving_solves.count(True) == skipping_solves.count(True)


def test_a_first_solve_that_fails_from_the_held_start_is_retried_from_the_line_to_the_goal(quadrotor):
    """A noisy first observation with a tilted, tumbling attitude (OCIL, T = 80, noise study
    style), with the held start state as the cold guess and no short-step rule: that cold solve
    does not converge (measured: not in 300 iterations), the retry from the straight line to the
    goal does (59), so the first update is made where it used to be skipped. Capped at 100
    iterations for a wide margin. The estimator's default (the line first, with the short-step
    rule) makes the same update, to the same optimum, within that cap (measured: one solve, 43
    iterations)."""
    from oip_drake.estimator import ESTIMATOR_SOLVER_OPTIONS

    start = quadrotor.normalised_state(
        np.array([-0.36, -0.53, -0.88, 0.24, 0.3, 0.11, 0.77, 0.41, -0.33, 0.35, -0.16, -0.75, 0.65])
    )

    def estimator_with(options):
        return ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=80, memory=None, initial_theta=default_guess(quadrotor),
            filter_settings=FilterSettings.from_scalars(quadrotor), solver_options=options,
        )  # fmt: skip

    held = estimator_with(
        replace(ESTIMATOR_SOLVER_OPTIONS, cold_state_guess="hold", short_step=0.0, max_iterations=100)
    )
    held.update(start)
    report = held.update(start)
    assert report.status == "updated"
    assert report.solver_iterations > 100

    default = estimator_with(ESTIMATOR_SOLVER_OPTIONS)
    assert default.solver.options.cold_state_guess == "line"
    default.update(start)
    first = default.update(start)
    assert first.status == "updated" and first.solver_iterations <= 100
    np.testing.assert_allclose(first.theta, report.theta, rtol=1e-6, atol=1e-9)


def test_a_failed_solve_is_retried_by_continuation_from_the_last_solution(quadrotor, r2_states, monkeypatch):
    """R2 (T_m = 10) with the warm solve of update 12 and both its cold retries made to fail:
    the continuation from update 11's solution reaches the optimum the warm solve reaches, so
    the update equals the unforced one (theta to 1e-8)."""
    from oip_drake.ocp import NewtonOCPSolver

    def run(forced_step):
        estimator = ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=100, memory=10, initial_theta=default_guess(quadrotor),
            filter_settings=FilterSettings.from_scalars(quadrotor),
        )  # fmt: skip
        calls = []
        solve = NewtonOCPSolver.solve

        def failing(self, theta, initial_state, horizon, **kwargs):
            solution = solve(self, theta, initial_state, horizon, **kwargs)
            forced = estimator.state.step + 1 == forced_step
            first, cold = not calls, kwargs.get("initial_states") is None
            if forced:
                calls.append(cold)
            if forced and (first or cold):
                return replace(solution, converged=False)
            return solution

        monkeypatch.setattr(NewtonOCPSolver, "solve", failing)
        reports = [estimator.update(r2_states[k]) for k in range(13)]
        monkeypatch.setattr(NewtonOCPSolver, "solve", solve)
        return reports, calls

    free, _ = run(forced_step=None)
    forced, calls = run(forced_step=12)
    # The warm solve, the two cold retries, then warm-started continuation steps.
    assert calls[:3] == [False, True, True] and len(calls) >= 4 and not any(calls[3:])
    assert forced[12].status == free[12].status == "updated"
    np.testing.assert_allclose(forced[12].theta, free[12].theta, rtol=1e-8, atol=1e-12)


# --- the relative floor ------------------------------------------------------------------------


def test_relative_floor_keeps_each_non_goal_entry_above_its_fraction_of_the_guess(quadrotor, r2_states):
    """A mass guessed 3x too large (true 1) with a wide prior: the filter brings it to about 1
    with the absolute floor only; with relative_floor 0.5 it never goes below 1.5 and reaches it."""
    from conftest import wide_mass_prior

    guess = default_guess(quadrotor)
    mass = quadrotor.parameter_layout.labels.index("mass")
    guess[mass] = 3.0

    def masses(relative_floor):
        estimator = ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=100, memory=10, initial_theta=guess,
            filter_settings=wide_mass_prior(quadrotor, relative_floor),
        )  # fmt: skip
        reports = [estimator.update(r2_states[k]) for k in range(25)]
        assert all(r.status == "updated" for r in reports[1:])
        return np.array([r.theta[mass] for r in reports])

    free, floored = masses(0.0), masses(0.5)
    assert free.min() < 1.1
    assert floored.min() == 1.5


def test_relative_floor_default_depends_on_the_residual_convention(quadrotor):
    from oip_drake.estimator import DEFAULT_RELATIVE_FLOOR

    def resolved(convention, relative_floor=None):
        return ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=20, memory=10, initial_theta=default_guess(quadrotor),
            filter_settings=FilterSettings.from_scalars(quadrotor, relative_floor=relative_floor),
            residual_convention=convention,
        ).filter_settings.relative_floor  # fmt: skip

    assert resolved("paper") == DEFAULT_RELATIVE_FLOOR == 0.03
    assert resolved("reference-code") == 0.0
    assert resolved("reference-code", 0.2) == 0.2 and resolved("paper", 0.0) == 0.0


def test_ocil_with_spread_guesses_keeps_solving_with_the_relative_floor(quadrotor, r2_states):
    """OCIL on R2 with the stress test's +-25 % guess of seed 3: with the absolute floor alone an
    entry (an inertia or the torque coefficient) reaches 1e-8 and updates are skipped (measured:
    9); with the default relative floor the entries rest on 3 % of their guess and none is."""
    from test_reliability import spread_guess

    guess = spread_guess(quadrotor, 3)
    non_goal = quadrotor.parameter_layout.non_goal_mask

    def run_ocil(relative_floor):
        estimator = ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=100, memory=None, initial_theta=guess,
            filter_settings=FilterSettings.from_scalars(quadrotor, relative_floor=relative_floor),
        )  # fmt: skip
        reports = [estimator.update(r2_states[k]) for k in range(100)]
        thetas = np.array([r.theta[non_goal] for r in reports])
        return sum(r.status.startswith("skipped") for r in reports), thetas

    skipped, thetas = run_ocil(0.0)
    assert skipped > 0 and (thetas <= 1e-8).any()
    skipped, thetas = run_ocil(None)
    lower = 0.03 * np.abs(guess[non_goal])
    assert skipped == 0 and (thetas >= lower).all() and (thetas == lower).any()


def test_the_covariance_check_accepts_singular_psd_matrices_and_refuses_indefinite_ones():
    """_is_psd's Cholesky shortcut settles positive definite matrices; a singular PSD matrix (which
    Cholesky refuses) and an indefinite one are decided by the smallest eigenvalue."""
    from oip_drake.estimator import _is_psd

    rng = np.random.default_rng(0)
    factor = rng.normal(size=(6, 6))
    assert _is_psd(factor @ factor.T + np.eye(6))
    singular = np.diag([2.0, 1.0, 0.0])
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(singular)
    assert _is_psd(singular)
    assert _is_psd(np.zeros((3, 3)))
    indefinite = np.diag([1.0, 1.0, -1e-6])
    assert not _is_psd(indefinite)
    assert _is_psd(np.diag([1.0, 1.0, -1e-14]))
    assert not _is_psd(np.diag([1.0, np.nan, 1.0])) and not _is_psd(np.diag([1.0, np.inf]))
