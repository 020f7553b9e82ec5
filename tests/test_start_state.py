"""The estimated start state: the joint filter on [theta; xi] against the observed start state."""

from dataclasses import replace

import numpy as np
import pytest
from conftest import R2_SCHEDULE, R3_SCHEDULE, default_guess, goal_errors

from oip_drake.estimator import FilterSettings, ShiftingHorizonEstimator


def run(model, observations, horizon, start_state, settings=None, convention="paper", memory=10):
    estimator = ShiftingHorizonEstimator(
        model, dt=0.15, horizon=horizon, memory=memory, initial_theta=default_guess(model),
        filter_settings=settings or FilterSettings.from_scalars(model), residual_convention=convention,
        start_state=start_state,
    )  # fmt: skip
    return [estimator.update(observations[k]) for k in range(horizon)]


@pytest.mark.parametrize("scenario", ["R2", "R4"])
def test_noise_free_runs_end_ten_times_closer_than_the_observed_start(
    quadrotor, r2_states, r3_states, scenario
):
    states, horizon, schedule = (
        (r2_states, 100, R2_SCHEDULE) if scenario == "R2" else (r3_states, 120, R3_SCHEDULE)
    )
    observed = goal_errors(quadrotor, run(quadrotor, states, horizon, "observed"), schedule)[0]
    reports = run(quadrotor, states, horizon, "estimated")
    estimated = goal_errors(quadrotor, reports, schedule)[0]
    assert all(r.status == "updated" for r in reports[1:])
    # Measured: R2 0.0032 against 0.068, R4 0.011 against 0.20. The issue asked for 2x; the docs
    # claim an order of magnitude better, which this checks.
    assert estimated[-1] <= 0.1 * observed[-1], (estimated[-1], observed[-1])
    # The warm start (the first-order predictor) makes about one Newton iteration per update on
    # clean data (measured 1.11 on R2, 1.14 on R4; 2.46 with the predictor's sign flipped).
    iterations = np.mean([r.solver_iterations for r in reports[2:]])
    assert iterations <= 1.3, iterations


def test_noisy_observations_find_the_goal_only_with_the_estimated_start(quadrotor, r2_states):
    """Normal noise 0.05 on all 13 entries: the observed start biases every prediction."""
    noisy = r2_states + np.random.default_rng(7).normal(0.0, 0.05, r2_states.shape)
    settings = FilterSettings.from_noise(quadrotor, 0.05)
    estimated = run(quadrotor, noisy, 100, "estimated", settings)
    observed = run(quadrotor, noisy, 100, "observed", settings)
    err_estimated = goal_errors(quadrotor, estimated, R2_SCHEDULE)[0]
    err_observed = goal_errors(quadrotor, observed, R2_SCHEDULE)[0]
    assert sum(r.status != "updated" for r in estimated[1:]) == 0
    # Measured: 0.0115 (estimated; 0.0128 before xi's covariance was kept on the unit quaternion)
    # against 0.067 (observed, no update skipped; with the absolute
    # floor alone the observed start skipped 33 updates and ended at 51).
    assert err_estimated[-1] < 0.1, err_estimated[-1]
    assert err_observed[-1] > 3 * err_estimated[-1]
    last = estimated[-1]
    assert abs(np.linalg.norm(last.start_state[6:10]) - 1.0) < 1e-12
    # The filtered current position is closer to the truth than the observed one, step by step
    # (measured medians 0.0649 against 0.0715 m).
    errors = [np.linalg.norm(r.state_estimate[:3] - r2_states[r.step, :3]) for r in estimated[30:]]
    raw = [np.linalg.norm(noisy[r.step, :3] - r2_states[r.step, :3]) for r in estimated[30:]]
    assert np.median(errors) < 0.95 * np.median(raw), (np.median(errors), np.median(raw))
    assert last.state_covariance.shape == (13, 13)
    assert np.linalg.eigvalsh(last.state_covariance).min() > -1e-12


def test_start_process_scale_sets_q_xi_to_that_multiple_of_r_on_the_measured_entries(quadrotor):
    """Q_xi = scale R on the measured entries (0 elsewhere); scale 1 keeps the default, which the
    estimator resolves to R."""

    def resolved_q_xi(settings, measurement=None):
        return ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=20, memory=5, initial_theta=default_guess(quadrotor),
            filter_settings=settings, measurement=measurement,
        ).filter_settings.start_process_covariance  # fmt: skip

    sigmas = np.linspace(0.1, 0.3, 3)
    default = resolved_q_xi(FilterSettings.from_noise(quadrotor, sigmas, "position"), "position")
    small = resolved_q_xi(
        FilterSettings.from_noise(quadrotor, sigmas, "position", start_process_scale=0.01), "position"
    )
    expected = np.zeros((13, 13))
    expected[:3, :3] = np.diag(sigmas**2)
    np.testing.assert_allclose(default, expected, rtol=1e-15)
    np.testing.assert_allclose(small, 0.01 * expected, rtol=1e-15)


def test_q_xi_acts_only_from_the_first_window_shift(quadrotor, r2_states):
    """Q_xi is added to xi's covariance when the window shifts, so with memory 5 the first
    shift is the update at k = 6: the updates before it equal the default's bit for bit."""
    noisy = r2_states + np.random.default_rng(11).normal(0.0, 0.05, r2_states.shape)
    settings = {
        scale: FilterSettings.from_noise(quadrotor, 0.05, start_process_scale=scale) for scale in (1.0, 0.1)
    }
    reports = {scale: run(quadrotor, noisy, 12, "estimated", settings[scale], memory=5) for scale in settings}
    default, small = reports[1.0], reports[0.1]
    assert all(r.status == "updated" for r in default[1:] + small[1:])
    for k in range(6):
        np.testing.assert_array_equal(default[k].theta, small[k].theta)
        np.testing.assert_array_equal(default[k].start_state, small[k].start_state)
    assert not np.array_equal(default[6].start_state, small[6].start_state)
    assert not np.array_equal(default[-1].theta, small[-1].theta)


def test_reference_code_convention_always_observes_the_start(quadrotor, r2_states):
    a = run(quadrotor, r2_states[:30], 30, "estimated", convention="reference-code")
    b = run(quadrotor, r2_states[:30], 30, "observed", convention="reference-code")
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.theta, y.theta)


def test_bad_start_state_options_are_rejected(quadrotor):
    with pytest.raises(ValueError, match="start_state"):
        ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=20, memory=5, initial_theta=default_guess(quadrotor),
            filter_settings=FilterSettings.from_scalars(quadrotor), start_state="true",
        )  # fmt: skip
    with pytest.raises(ValueError, match="sigma"):
        FilterSettings.from_noise(quadrotor, -1.0)
    for bad in (-0.1, float("nan"), True, "0.01"):
        with pytest.raises(ValueError, match="start_process_scale"):
            FilterSettings.from_noise(quadrotor, 0.5, start_process_scale=bad)

    with pytest.raises(ValueError, match="reanchor_inflation"):
        ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=20, memory=5, initial_theta=default_guess(quadrotor),
            filter_settings=replace(FilterSettings.from_scalars(quadrotor), reanchor_inflation=0.5),
        )  # fmt: skip
    with pytest.raises(ValueError, match="start_noise_covariance"):
        ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=20, memory=5, initial_theta=default_guess(quadrotor),
            filter_settings=replace(FilterSettings.from_scalars(quadrotor), start_noise_covariance=np.eye(3)),
        )  # fmt: skip


def test_a_start_state_known_to_the_sensor_noise_of_zero_follows_the_observed_start(quadrotor, r2_states):
    """start_noise_covariance -> 0: xi's prior, Q_xi and the re-anchoring all trust the observation,
    so the estimated start state reduces to the observed one (an independent check of the joint
    filter: the two code paths differ in everything but the OCP)."""

    settings = replace(
        FilterSettings.from_scalars(quadrotor), goal_random_walk=0.0
    )  # as the observed start's
    trusted = replace(settings, start_noise_covariance=1e-9 * settings.measurement_covariance)
    observed = goal_errors(quadrotor, run(quadrotor, r2_states, 100, "observed", settings), R2_SCHEDULE)[0]
    default = goal_errors(quadrotor, run(quadrotor, r2_states, 100, "estimated", settings), R2_SCHEDULE)[0]
    estimated = goal_errors(quadrotor, run(quadrotor, r2_states, 100, "estimated", trusted), R2_SCHEDULE)[0]
    np.testing.assert_allclose(estimated, observed, rtol=1e-3)
    assert np.max(np.abs(default - observed) / observed) > 0.1


def test_re_anchoring_moves_xi_towards_the_observation_and_holds_theta_and_its_covariance(
    quadrotor, r2_states
):
    settings = FilterSettings.from_noise(quadrotor, 0.05)
    estimator = ShiftingHorizonEstimator(
        quadrotor, dt=0.15, horizon=100, memory=10, initial_theta=default_guess(quadrotor),
        filter_settings=settings,
    )  # fmt: skip
    s, n = quadrotor.parameter_size, quadrotor.state_size
    rng = np.random.default_rng(3)
    A = rng.normal(size=(s + n, s + n))
    covariance = 1e-3 * A @ A.T + np.diag(np.full(s + n, 1e-3))
    start = quadrotor.normalised_state(r2_states[10] + np.r_[np.full(3, 0.1), np.zeros(n - 3)])
    theta = default_guess(quadrotor)
    new_start, new_covariance = estimator._reanchor(start, theta, covariance, r2_states[10])
    np.testing.assert_allclose(new_covariance[:s, :s], covariance[:s, :s], rtol=1e-12, atol=1e-18)
    before, after = (np.linalg.norm(x[:3] - r2_states[10, :3]) for x in (start, new_start))
    assert after < 0.9 * before, (before, after)
    assert np.trace(new_covariance[s:, s:]) < np.trace(covariance[s:, s:])
    # The closed form, written out: the Kalman update of xi alone (every entry measured, noise
    # reanchor_inflation R_start), theta held with its cross-covariance carried along, then the
    # projection onto the unit quaternion and its derivative.
    P_xx, P_tx = covariance[s:, s:], covariance[:s, s:]
    noise = settings.reanchor_inflation * estimator.filter_settings.start_noise_covariance
    gain = P_xx @ np.linalg.inv(P_xx + noise)
    xi = start + gain @ (r2_states[10] - start)
    J = quadrotor.normalised_state_jacobian(xi)
    np.testing.assert_allclose(new_start, quadrotor.normalised_state(xi), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(new_covariance[s:, s:], J @ (P_xx - gain @ P_xx) @ J.T, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(
        new_covariance[:s, s:], P_tx @ (np.eye(n) - gain).T @ J.T, rtol=1e-9, atol=1e-15
    )
    with pytest.raises(ValueError, match="held"):
        from oip_drake.ekf import kalman_update

        kalman_update(theta, covariance[:s, :s], np.eye(s)[:2], np.zeros(2), np.eye(2), held=np.array([0, 1]))


def test_the_quadrotors_normalisation_derivative_matches_finite_differences(quadrotor):
    x = np.random.default_rng(3).normal(0.0, 0.5, 13)
    x[6:10] *= 1.7
    step = 1e-6
    columns = [
        (quadrotor.normalised_state(x + step * e) - quadrotor.normalised_state(x - step * e)) / (2 * step)
        for e in np.eye(13)
    ]
    assert np.allclose(quadrotor.normalised_state_jacobian(x), np.array(columns).T, atol=1e-8)


@pytest.mark.parametrize(
    ("memory", "reanchor_inflation"),
    [(None, 2.0), (10, 2.0), (10, None)],
    ids=["ocil", "shifting", "no-reanchoring"],
)
def test_the_start_state_covariance_carries_no_variance_off_the_unit_quaternion(
    quadrotor, r2_states, memory, reanchor_inflation
):
    """xi's quaternion is kept at unit norm, so the joint covariance has no variance along it
    (neither in xi's block nor in its correlation with theta): the filter cannot explain an
    innovation by a change of norm that the projection would undo. Without re-anchoring the
    window shift's own mapping is what keeps it so."""
    noisy = r2_states + np.random.default_rng(11).normal(0.0, 0.2, r2_states.shape)
    settings = replace(FilterSettings.from_noise(quadrotor, 0.2), reanchor_inflation=reanchor_inflation)
    estimator = ShiftingHorizonEstimator(
        quadrotor, dt=0.15, horizon=30, memory=memory, initial_theta=default_guess(quadrotor),
        filter_settings=settings, start_state="estimated",
    )  # fmt: skip
    s, checked = quadrotor.parameter_size, 0
    for k in range(30):
        report = estimator.update(noisy[k])
        if estimator.state.start_estimate is None:
            continue
        covariance = estimator.state.covariance
        radial = np.zeros(covariance.shape[0])
        radial[s + 6 : s + 10] = estimator.state.start_estimate[6:10]
        assert abs(np.linalg.norm(radial) - 1.0) < 1e-12
        assert np.linalg.norm(covariance @ radial) <= 1e-12 * np.abs(covariance).max(), (k, report.status)
        checked += 1
    assert checked >= 29


def _batch_posterior_check(memory, skipped, gate=False, process=0.0):
    """The linear-Gaussian point mass with only the goal and xi unknown, Q_xi = 0 and no
    re-anchoring: the estimator's goal, its covariance, its state estimate and that estimate's
    covariance equal the batch Kalman posterior over the observations it used (finite-difference
    Jacobians of the exact OCP solution map, which is affine here). ``skipped`` observations are
    NaN, or outliers the innovation gate rejects (``gate``). With ``process`` > 0 the goal is a
    random walk (Q = process I on its entries): then the reference is the sequential Kalman
    filter of that model, written out here."""
    from oip_drake.models import get_model
    from oip_drake.ocp import NewtonOCPSolver, NewtonOptions

    model = get_model("point-mass")
    dt, T = 0.15, 20
    s, n = model.parameter_size, model.state_size
    goal = model.parameter_layout.goal_slice
    true = model.default_theta()
    guess = true.copy()
    guess[goal] = [0.5, 0.5, 0.2, -0.1]
    solver = NewtonOCPSolver(model, dt, NewtonOptions(max_iterations=300))

    def trajectory(z):
        theta = true.copy()
        theta[goal] = z[:4]
        return solver.solve(theta, z[4:], T).states

    sigma = 0.05
    observations = trajectory(np.concatenate([true[goal], [0.0, 0.0, 0.3, -0.2]]))
    observations = observations + np.random.default_rng(1).normal(0, sigma, (T + 1, n))
    R = sigma**2 * np.eye(n)
    P0 = np.zeros((s, s))
    P0[goal, goal] = np.diag([4.0, 4.0, 1.0, 1.0])
    Q = np.zeros((s, s))
    Q[goal, goal] = process * np.eye(4)
    settings = FilterSettings(
        initial_covariance=P0, measurement_covariance=R, start_process_covariance=np.zeros((n, n)),
        reanchor_inflation=None, relative_floor=0.0, start_hypothesis_steps=0,
        process_covariance=Q if process else None, goal_random_walk=0.0,
    )  # fmt: skip
    estimator = ShiftingHorizonEstimator(
        model, dt=dt, horizon=T, memory=memory, initial_theta=guess, filter_settings=settings,
        innovation_gate=50.0 if gate else None,
    )  # fmt: skip
    fed = observations.copy()
    fed[skipped] = 100.0 if gate else np.nan
    reports = [estimator.update(fed[k]) for k in range(T)]
    expected = "skipped-innovation-gate" if gate else "skipped-non-finite-observation"
    assert [reports[k].status for k in skipped] == [expected] * len(skipped)

    prior = np.concatenate([guess[goal], observations[0]])
    prior_covariance = np.zeros((8, 8))
    prior_covariance[:4, :4] = P0[goal, goal]
    prior_covariance[4:, 4:] = R
    base = trajectory(prior)
    jacobian = np.stack([(trajectory(prior + 1e-3 * e) - base) / 1e-3 for e in np.eye(8)], axis=2)
    used = [t for t in range(1, T) if t not in skipped]
    if process:
        posterior, posterior_covariance = prior.copy(), prior_covariance.copy()
        for t in range(1, T):
            posterior_covariance[:4, :4] += Q[goal, goal]  # the drift of every step, skipped or not
            if t not in used:
                continue
            H = jacobian[t]
            S = H @ posterior_covariance @ H.T + R
            gain = posterior_covariance @ H.T @ np.linalg.inv(S)
            posterior = posterior + gain @ (observations[t] - base[t] - H @ (posterior - prior))
            posterior_covariance = posterior_covariance - gain @ H @ posterior_covariance
    else:
        H = np.concatenate([jacobian[t] for t in used])
        residual = np.concatenate([observations[t] - base[t] for t in used])
        S = H @ prior_covariance @ H.T + np.kron(np.eye(len(used)), R)
        gain = prior_covariance @ H.T @ np.linalg.inv(S)
        posterior = prior + gain @ residual
        posterior_covariance = prior_covariance - gain @ H @ prior_covariance
    last = reports[-1]
    np.testing.assert_allclose(last.theta[goal], posterior[:4], atol=1e-8)
    scale = np.abs(posterior_covariance[:4, :4]).max()
    np.testing.assert_allclose(
        last.covariance[goal, goal], posterior_covariance[:4, :4], rtol=1e-6, atol=1e-9 * scale
    )
    state = base[T - 1] + jacobian[T - 1] @ (posterior - prior)
    np.testing.assert_allclose(last.state_estimate, state, atol=1e-8)
    state_covariance = jacobian[T - 1] @ posterior_covariance @ jacobian[T - 1].T
    np.testing.assert_allclose(last.state_covariance, state_covariance, rtol=1e-6, atol=1e-9 * scale)


@pytest.mark.parametrize("memory", [None, 4])
def test_the_joint_filter_is_the_batch_posterior_on_a_linear_gaussian_agent(memory):
    _batch_posterior_check(memory, [])


@pytest.mark.parametrize("skipped", [[], [6, 10, 14]])
def test_the_joint_filter_with_process_noise_is_the_sequential_kalman_filter(skipped):
    """Q > 0 (a goal that may drift): the reference is the Kalman filter of the random walk,
    whose covariance also grows by Q at a step whose observation is missing (it used not to)."""
    _batch_posterior_check(None, skipped, process=1e-2)


@pytest.mark.parametrize(("skipped", "gate"), [([8], False), ([6, 10, 14], False), ([8], True)])
def test_a_skipped_observation_keeps_the_start_state_estimate_when_the_window_moves(skipped, gate):
    # Before the fix, a skip re-anchored xi at the next window start's raw observation, with its
    # prior covariance and no correlation with theta: 3-12x the exact posterior's goal error.
    _batch_posterior_check(4, skipped, gate)


def test_unmeasured_start_variance_defaults_to_the_models_and_takes_a_number_or_a_vector(
    quadrotor, point_mass
):
    """None (the default) takes the model's prior for the entries the observation does not
    measure (the quadrotors: 0.01 on attitude and rates, 1 elsewhere; other models 1); a number
    sets every such entry, a vector each; the measured entries keep R."""

    def prior(model, settings, measurement="position"):
        estimator = ShiftingHorizonEstimator(
            model, dt=0.15, horizon=20, memory=5, initial_theta=model.default_theta(),
            filter_settings=settings, measurement=measurement,
        )  # fmt: skip
        return np.diag(estimator._start_prior())

    settings = FilterSettings.from_scalars(quadrotor, R=1e-4, measurement_size=3)
    np.testing.assert_array_equal(prior(quadrotor, settings), [1e-4] * 3 + [1.0] * 3 + [0.01] * 7)
    np.testing.assert_array_equal(
        prior(quadrotor, replace(settings, unmeasured_start_variance=0.5)), [1e-4] * 3 + [0.5] * 10
    )
    per_entry = np.arange(1.0, 14.0)
    np.testing.assert_array_equal(
        prior(quadrotor, replace(settings, unmeasured_start_variance=per_entry)),
        [1e-4] * 3 + list(per_entry[3:]),
    )
    generic = FilterSettings.from_scalars(point_mass, R=1e-4, measurement_size=2)
    assert set(prior(point_mass, generic)[2:]) == {1.0}
    for bad in (0.0, -1.0, float("nan"), np.ones(12), "wide", True):
        with pytest.raises(ValueError, match="unmeasured_start_variance: expected a positive number or 13"):
            prior(quadrotor, replace(settings, unmeasured_start_variance=bad))
