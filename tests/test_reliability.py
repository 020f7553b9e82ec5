"""Reliability: bad observations, the chi-square gate, partial measurements, stress and memory."""

from dataclasses import replace

import numpy as np
import pytest
from conftest import R2_SCHEDULE, R3_SCHEDULE, default_guess, goal_errors

from oip_drake.estimator import (
    DEFAULT_GOAL_RANDOM_WALK,
    STATUS_SKIPPED_GATE,
    STATUS_SKIPPED_OBSERVATION,
    FilterSettings,
    ShiftingHorizonEstimator,
)
from oip_drake.measurement import measurement_indices, selection_matrix


def make(model, horizon=100, memory=10, theta0=None, settings=None, **kwargs):
    if settings is None:
        size = len(measurement_indices(model, kwargs.get("measurement")))
        settings = FilterSettings.from_scalars(model, measurement_size=size)
    return ShiftingHorizonEstimator(
        model, dt=0.15, horizon=horizon, memory=memory,
        initial_theta=default_guess(model) if theta0 is None else theta0,
        filter_settings=settings, **kwargs,
    )  # fmt: skip


def feed(estimator, observations):
    return [estimator.update(y) for y in observations]


def all_finite(reports):
    return all(np.isfinite(r.theta).all() and np.isfinite(r.covariance).all() for r in reports)


# --- bad observations --------------------------------------------------------------------------


def test_nan_and_inf_observations_are_skipped_and_the_run_recovers(quadrotor, r2_states):
    clean = feed(make(quadrotor), r2_states[:100])
    rng = np.random.default_rng(5)
    # The last ten steps stay clean, so that the run has time to recover (with a constant goal
    # and bad steps at 96 and 98 the final err3 measured 2.006x the clean run's: those updates
    # are simply missing). Measured with the goal's random walk: err13 7.5e-6 against 4.3e-6,
    # err3 5.9e-7 against 3.0e-7 (1.98x: the walk keeps the goal moving on the last steps).
    bad_steps = sorted(rng.choice(np.arange(1, 90), size=10, replace=False).tolist())
    observations = r2_states[:100].copy()
    for i, step in enumerate(bad_steps):
        entry = rng.integers(13)
        observations[step, entry] = (np.nan, np.inf, -np.inf)[i % 3]
    estimator = make(quadrotor)
    reports = feed(estimator, observations)
    skipped = [r.step for r in reports if r.status == STATUS_SKIPPED_OBSERVATION]
    assert skipped == bad_steps
    # The estimate is held over a skipped step, the covariance takes only theta's random walk
    # (the goal's, on its position entries).
    s = quadrotor.parameter_size
    walk = estimator.process_covariance
    assert np.count_nonzero(walk) == 3 and np.allclose(
        np.diag(walk)[quadrotor.goal_position_parameter_indices], DEFAULT_GOAL_RANDOM_WALK
    )
    for step in bad_steps:
        np.testing.assert_array_equal(reports[step].theta, reports[step - 1].theta)
        held = reports[step - 1].covariance.copy()
        held[:s, :s] += walk
        np.testing.assert_array_equal(reports[step].covariance, held)
    assert all_finite(reports)
    err13_clean, err3_clean = goal_errors(quadrotor, clean, R2_SCHEDULE)
    err13, err3 = goal_errors(quadrotor, reports, R2_SCHEDULE)
    assert err13[-1] <= 2 * err13_clean[-1], (err13[-1], err13_clean[-1])
    assert err3[-1] <= 2 * err3_clean[-1], (err3[-1], err3_clean[-1])


def test_non_finite_first_observation_uses_the_next_one_as_start_state(quadrotor, r2_states):
    observations = r2_states[:30].copy()
    observations[0] = np.nan
    estimator = make(quadrotor)
    reports = feed(estimator, observations)
    assert reports[0].status == STATUS_SKIPPED_OBSERVATION
    assert all(r.status == "updated" for r in reports[1:]), [r.status for r in reports]
    assert all_finite(reports)
    # Update 1's window starts at 0; its start state falls back to the observation at 1.
    start = estimator.observed_start_state(estimator.state, estimator.state.observations, 0, 1)
    np.testing.assert_array_equal(start, r2_states[1])


def test_start_state_fills_unmeasured_entries_from_prediction_then_later_rows_then_default(quadrotor):
    estimator = make(quadrotor, measurement="position")
    n = quadrotor.state_size
    state = estimator.initial_state()
    observations = np.full((101, 3), np.nan)
    observations[2] = (1.0, 2.0, 3.0)
    observations[3] = (4.0, 5.0, 6.0)
    start = estimator.observed_start_state(state, observations, 2, 3)
    expected = quadrotor.default_initial_state().copy()
    expected[:3] = (1.0, 2.0, 3.0)
    expected[3:6] = 3.0 / 0.15  # forward differences of the positions (no row 1)
    np.testing.assert_allclose(start, expected, rtol=1e-12)
    observations[1] = (0.0, 0.0, 0.0)  # central differences once the row before exists
    start = estimator.observed_start_state(state, observations, 2, 3)
    np.testing.assert_allclose(start[3:6], np.array([4.0, 5.0, 6.0]) / 0.3, rtol=1e-12)
    # Non-finite at the window start: the first later row with the entry.
    observations[2, 1] = np.nan
    start = estimator.observed_start_state(state, observations, 2, 3)
    np.testing.assert_array_equal(start[:3], (1.0, 5.0, 3.0))
    # A prediction of the start state wins over later rows and the default.
    state, _ = estimator.advance(state, np.zeros(3))
    state, report = estimator.advance(state, np.zeros(3))
    assert report.status == "updated"
    predicted = state.warm_start.states[0]
    start = estimator.observed_start_state(state, observations, 0, 3)
    np.testing.assert_array_equal(start[6:], predicted[6:])
    assert start.shape == (n,)


# --- the chi-square gate ------------------------------------------------------------------------


def test_gate_rejects_outliers_and_holds_the_estimate(quadrotor, r2_states):
    """With the observed start state, where an outlier would also become a later start state."""
    clean = feed(make(quadrotor, start_state="observed"), r2_states[:60])
    assert all(r.status != STATUS_SKIPPED_GATE for r in clean)  # off by default
    largest = max(r.normalised_innovation for r in clean[1:])
    observations = r2_states[:60].copy()
    outliers = [25, 40]
    observations[outliers, :3] += 1.0  # 1 m jumps
    gated = feed(make(quadrotor, innovation_gate=10 * largest, start_state="observed"), observations)
    assert [r.step for r in gated if r.status == STATUS_SKIPPED_GATE] == outliers
    for step in outliers:
        np.testing.assert_array_equal(gated[step].theta, gated[step - 1].theta)
        assert gated[step].normalised_innovation > 10 * largest
    # A rejected observation is no later start state: the gated run stays close to the clean one.
    _, err3_clean = goal_errors(quadrotor, clean, R2_SCHEDULE)
    _, err3_gated = goal_errors(quadrotor, gated, R2_SCHEDULE)
    assert err3_gated[-1] <= 2 * err3_clean[-1], (err3_gated[-1], err3_clean[-1])
    ungated = feed(make(quadrotor, start_state="observed"), observations)
    _, err3_ungated = goal_errors(quadrotor, ungated, R2_SCHEDULE)
    assert err3_ungated[-1] > 1.5 * err3_clean[-1]  # measured: 6.77 ungated, 3.79 clean, 3.29 gated


def test_a_gate_that_never_triggers_changes_nothing(quadrotor, r2_states):
    plain = feed(make(quadrotor), r2_states[:25])
    gated = feed(make(quadrotor, innovation_gate=1e300), r2_states[:25])
    for a, b in zip(plain, gated, strict=True):
        np.testing.assert_array_equal(a.theta, b.theta)


# --- partial measurements -----------------------------------------------------------------------


def test_identity_selection_equals_the_full_state_filter(quadrotor, r2_states):
    full = feed(make(quadrotor), r2_states[:30])
    order = list(range(13))
    same = feed(make(quadrotor, measurement=order), r2_states[:30])
    # A permuted full selection with R permuted alike is the same filter up to round-off.
    permutation = np.random.default_rng(1).permutation(13)
    permuted = feed(make(quadrotor, measurement=permutation.tolist()), r2_states[:30, permutation])
    for a, b, c in zip(full, same, permuted, strict=True):
        np.testing.assert_array_equal(a.theta, b.theta)
        np.testing.assert_allclose(c.theta, a.theta, rtol=1e-9, atol=1e-12)


def test_position_measurement_uses_the_selected_rows_of_the_sensitivity(quadrotor, r2_states):
    """One update measured by position (observed start state, full horizon) equals the EKF with
    C = S dx/dtheta computed here, at a step whose innovation is not zero (at step 1 the
    position does not depend on theta); the rows of the velocities instead give another theta."""
    from oip_drake.ekf import kalman_update
    from oip_drake.pdp import solution_sensitivity

    indices = measurement_indices(quadrotor, "position")
    estimator = make(quadrotor, memory=None, measurement="position", start_state="observed")
    state = estimator.initial_state()
    step = 5
    for k in range(step):
        state, _ = estimator.advance(state, r2_states[k, :3])
    new_state, report = estimator.advance(state, r2_states[step, :3])
    assert report.status == "updated"
    start = estimator.observed_start_state(state, new_state.observations, 0, step)
    solution = estimator.solver.solve(state.theta, start, 100)
    sensitivity = solution_sensitivity(estimator.solver.derivatives, solution, state.theta, stop_index=step)
    settings = estimator.filter_settings

    def filtered(rows):
        S = selection_matrix(rows, 13)
        return kalman_update(
            state.theta, state.covariance, S @ sensitivity.state[step],
            r2_states[step, :3] - S @ solution.states[step], settings.measurement_covariance,
        ).theta  # fmt: skip

    expected = filtered(indices)
    assert np.abs(expected - state.theta).max() > 1e-3  # an informative update
    np.testing.assert_allclose(report.theta, expected, rtol=1e-8, atol=1e-12)
    assert np.abs(filtered([3, 4, 5]) - expected).max() > 1e-3
    assert settings.measurement_covariance.shape == (3, 3)


def test_position_only_estimator_finds_the_first_goal(quadrotor, r2_states):
    """The observed start state; with the estimated one, position-only R2 settles later (see
    docs/method.md: err3 at k = 19 about 100 against 42)."""
    settings = FilterSettings.from_scalars(quadrotor, measurement_size=3)
    reports = feed(
        make(quadrotor, horizon=100, measurement="position", settings=settings, start_state="observed"),
        r2_states[:20, :3],
    )
    _, err3 = goal_errors(quadrotor, reports, R2_SCHEDULE)
    assert all_finite(reports)
    assert err3[19] < 0.5 * err3[1], (err3[1], err3[19])


@pytest.mark.parametrize(
    "spec, message",
    [
        ([], "at least one"),
        ([0, 0], "distinct"),
        ([13], "outside"),
        ([-1], "outside"),
        ([1.5], "integer"),
        ("speed", "expected one of"),
        (7, "sequence"),
    ],
)
def test_bad_measurement_specs(quadrotor, spec, message):
    with pytest.raises(ValueError, match=f"measurement: .*{message}"):
        measurement_indices(quadrotor, spec)


def test_named_measurements(quadrotor, point_mass):
    assert measurement_indices(quadrotor, "position") == (0, 1, 2)
    assert measurement_indices(quadrotor, "xy") == (0, 1)
    assert measurement_indices(quadrotor, "0,1,5") == (0, 1, 5)
    assert measurement_indices(point_mass, None) == (0, 1, 2, 3)


# --- stress: random +-25 % initial guesses ------------------------------------------------------


def spread_guess(model, seed, spread=0.25):
    rng = np.random.default_rng(seed)
    theta = default_guess(model)
    mask = model.parameter_layout.non_goal_mask
    theta[mask] = model.default_theta()[mask] * (1 + spread * 2 * (rng.uniform(size=mask.sum()) - 0.5))
    return theta


@pytest.mark.parametrize("memory", [None, 10], ids=["r3-ocil", "r4-shifting"])
def test_stress_random_guesses_never_produce_nan(quadrotor, r3_states, memory):
    """20 seeds of R3 / R4 with +-25 % non-goal guesses: no NaN anywhere (the reference code's
    OCIL diverged to NaN on one of five seeds) and, as docs/reliability.md reports, no skipped
    update; the final err13 (measured medians 5.93 and 0.00053, err13 > 10 in 1 and 0 runs) is
    bounded with some room, and printed."""
    final_errors, skipped = [], []
    for seed in range(20):
        reports = feed(
            make(quadrotor, horizon=120, memory=memory, theta0=spread_guess(quadrotor, seed)), r3_states[:120]
        )
        assert all_finite(reports), seed
        assert all(np.isfinite(r.goal).all() for r in reports)
        err13, _ = goal_errors(quadrotor, reports, R3_SCHEDULE)
        final_errors.append(err13[-1])
        skipped.append(sum(r.status.startswith("skipped") for r in reports))
    final_errors = np.array(final_errors)
    print(f"memory={memory}: err13 > 10 at the end in {(final_errors > 10).sum()} of 20 seeds; "
          f"median final err13 {np.median(final_errors):.3g}; skipped updates per run {skipped}")  # fmt: skip
    assert np.isfinite(final_errors).all()
    assert skipped == [0] * 20, skipped
    if memory is None:
        assert np.median(final_errors) < 10.0 and (final_errors > 10).sum() <= 2
    else:
        assert np.median(final_errors) < 0.005 and (final_errors > 10).sum() == 0


# --- numerical failure --------------------------------------------------------------------------


def test_warm_start_cap_returns_the_best_iterate_unconverged(quadrotor):
    from oip_drake.ocp import NewtonOCPSolver, NewtonOptions, Policy

    theta = quadrotor.default_theta()
    theta[quadrotor.parameter_layout.goal_slice] = quadrotor.goal_from_position((2, 10, 1))
    x0 = quadrotor.default_initial_state()
    solver = NewtonOCPSolver(quadrotor, 0.15, NewtonOptions(warm_max_iterations=1))
    cold = solver.solve(theta, x0, 30)
    assert cold.converged and cold.iterations > 1
    hover = np.tile(quadrotor.nominal_input(theta), (30, 1))
    warm = solver.solve(
        theta, x0, 30, initial_policy=Policy(hover, np.tile(x0, (30, 1)), np.zeros((30, 4, 13)))
    )
    assert not warm.converged and warm.iterations == 1
    start_cost = solver.total_cost(theta, solver.rollout(theta, x0, hover), hover)
    assert np.isfinite(warm.states).all() and warm.cost <= start_cost


def test_estimated_start_state_is_not_moved_by_outliers(quadrotor, r2_states):
    """An outlier is fused once, never used as a start state: with a constant goal the ungated
    run stays near the clean one; with the goal's random walk (the default) the goal takes part
    of the outliers' residuals, and the run still ends far closer than the observed start
    state's, whose later windows start from an outlier."""
    observations = r2_states[:60].copy()
    observations[[25, 40], :3] += 1.0
    constant_goal = replace(FilterSettings.from_scalars(quadrotor), goal_random_walk=0.0)
    clean = feed(make(quadrotor, settings=constant_goal), r2_states[:60])
    ungated = feed(make(quadrotor, settings=constant_goal), observations)
    _, err3_clean = goal_errors(quadrotor, clean, R2_SCHEDULE)
    _, err3_ungated = goal_errors(quadrotor, ungated, R2_SCHEDULE)
    # Measured with a constant goal: 17.2 with the outliers, 20.7 clean (observed start: 6.77
    # against 3.79).
    assert err3_ungated[-1] <= 1.5 * err3_clean[-1], (err3_ungated[-1], err3_clean[-1])
    # Measured with the walk: 0.24 with the outliers, 0.028 clean; observed start 6.77.
    _, err3_walk = goal_errors(quadrotor, feed(make(quadrotor), observations), R2_SCHEDULE)
    observed = feed(make(quadrotor, start_state="observed"), observations)
    _, err3_observed = goal_errors(quadrotor, observed, R2_SCHEDULE)
    assert err3_walk[-1] < 0.1 * err3_observed[-1], (err3_walk[-1], err3_observed[-1])
