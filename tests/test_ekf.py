"""The parameter filter against the closed-form Kalman filter, and its invariants."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from oip_drake.ekf import apply_floor, kalman_update


def test_filter_equals_closed_form_posterior_on_linear_gaussian_problem():
    rng = np.random.default_rng(0)
    s, n, steps = 5, 3, 12
    theta_true = rng.normal(size=s)
    theta0 = np.zeros(s)
    A = rng.normal(size=(s, s))
    P0 = A @ A.T + 0.1 * np.eye(s)
    B = rng.normal(size=(n, n))
    R = B @ B.T + 0.05 * np.eye(n)
    theta, P = theta0.copy(), P0.copy()
    information = np.linalg.inv(P0)
    information_vector = information @ theta0
    for _ in range(steps):
        C = rng.normal(size=(n, s))
        y = C @ theta_true + rng.multivariate_normal(np.zeros(n), R)
        update = kalman_update(theta, P, C, y - C @ theta, R)
        theta, P = update.theta, update.covariance
        information += C.T @ np.linalg.solve(R, C)
        information_vector += C.T @ np.linalg.solve(R, y)
    posterior = np.linalg.inv(information)
    np.testing.assert_allclose(P, posterior, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(theta, posterior @ information_vector, rtol=1e-9, atol=1e-12)


def test_process_noise_inflates_prior():
    P = np.eye(2)
    C = np.array([[1.0, 0.0]])
    R = np.eye(1)
    without = kalman_update(np.zeros(2), P, C, np.ones(1), R)
    with_q = kalman_update(np.zeros(2), P, C, np.ones(1), R, process_covariance=np.eye(2))
    # Scalar case: K = P^- / (P^- + R); P^- = 1 without Q, 2 with Q.
    assert abs(without.theta[0] - 0.5) < 1e-15 and abs(with_q.theta[0] - 2 / 3) < 1e-15
    assert abs(with_q.covariance[1, 1] - 2.0) < 1e-15


def test_floor_applies_only_to_masked_entries():
    theta = np.array([-1.0, 0.5, -3.0])
    out = apply_floor(theta, np.array([True, True, False]), 1e-8)
    np.testing.assert_array_equal(out, [1e-8, 0.5, -3.0])


finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    s=st.integers(1, 6),
    n=st.integers(1, 4),
    scale=st.floats(1e-8, 1e3),
)
def test_covariance_stays_symmetric_psd_and_zero_innovation_keeps_theta(seed, s, n, scale):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(s, s))
    P = scale * (A @ A.T)
    R = np.diag(rng.uniform(1e-9, 1.0, size=n))
    C = rng.normal(size=(n, s)) * rng.uniform(0, 100)
    theta = rng.normal(size=s)
    update = kalman_update(theta, P, C, np.zeros(n), R)
    np.testing.assert_array_equal(update.theta, theta)
    assert np.array_equal(update.covariance, update.covariance.T)
    eigenvalues = np.linalg.eigvalsh(update.covariance)
    assert eigenvalues.min() >= -1e-10 * max(1.0, np.abs(P).max())
    # The posterior never exceeds the prior.
    assert np.linalg.eigvalsh(P - update.covariance).min() >= -1e-8 * max(1.0, np.abs(P).max())


def test_a_held_entry_keeps_its_value_and_the_covariance_is_the_closed_form_schmidt_update():
    """Two entries, the second observed (H = [0, 1]), the first held: K = [0, b / (b + r)], and the
    Joseph form gives P+ = [[a, c r / (b + r)], [c r / (b + r), b r / (b + r)]]."""
    a, b, c, r, e = 2.0, 0.5, 0.3, 0.25, 0.7
    update = kalman_update(
        np.array([1.0, -1.0]), np.array([[a, c], [c, b]]), np.array([[0.0, 1.0]]), np.array([e]),
        np.array([[r]]), held=np.array([True, False]),
    )  # fmt: skip
    gain = b / (b + r)
    np.testing.assert_allclose(update.theta, [1.0, -1.0 + gain * e], rtol=1e-14)
    expected = np.array([[a, c * r / (b + r)], [c * r / (b + r), b * r / (b + r)]])
    np.testing.assert_allclose(update.covariance, expected, rtol=1e-14)
    free = kalman_update(np.array([1.0, -1.0]), np.array([[a, c], [c, b]]), np.array([[0.0, 1.0]]),
                         np.array([e]), np.array([[r]]))  # fmt: skip
    assert free.theta[0] != 1.0 and free.covariance[0, 0] < a
