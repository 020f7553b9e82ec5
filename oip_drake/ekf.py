"""The parameter filter: one extended-Kalman-filter update of theta.

theta is the state of a random-walk system (theta_t = theta_{t-1}, process noise Q, zero in the
paper; the estimator also adds Q at a step whose update it skips) observed through the OCP
solution: y_t = x_hat_t(theta) + v_t, linearised with C_t = d x_hat_t / d theta from PDP. The
covariance update uses the Joseph form, which keeps P symmetric positive semi-definite in
floating point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class FilterUpdate:
    """The result of :func:`kalman_update`.

    Args:
        theta: the updated estimate.
        covariance: its covariance (Joseph form).
        gain: K (s x n).
        innovation_covariance: S (n x n).
        normalised_innovation: the innovation's squared Mahalanobis length e' S^-1 e (for
            chi-square gating).
    """

    theta: np.ndarray
    covariance: np.ndarray
    gain: np.ndarray
    innovation_covariance: np.ndarray
    normalised_innovation: float


def kalman_update(
    theta: np.ndarray,
    covariance: np.ndarray,
    sensitivity: np.ndarray,
    innovation: np.ndarray,
    measurement_covariance: np.ndarray,
    process_covariance: np.ndarray | None = None,
    held: np.ndarray | None = None,
) -> FilterUpdate:
    """theta^- = theta, P^- = P + Q, K = P^- C' S^-1, theta+ = theta^- + K e, Joseph-form P.

    ``theta`` and ``covariance`` are the prior estimate and P, ``sensitivity`` C (n x s),
    ``innovation`` e = y - x_hat (n,), ``measurement_covariance`` R and ``process_covariance``
    Q (None: 0). ``held`` (a boolean mask of theta's entries) zeroes those rows of K (a Schmidt,
    or consider, update): the held entries keep their value and, with Q = 0, their covariance
    block, and the Joseph form keeps P the covariance of the estimate with that gain (exactly so
    when the measurement noise is independent of the prior's error).
    """
    if held is not None:
        held = np.asarray(held)
        if held.dtype != bool or held.shape != theta.shape:
            raise ValueError(
                f"held: expected a boolean mask of shape {theta.shape}, got {held.dtype} {held.shape}"
            )
    prior = covariance if process_covariance is None else covariance + process_covariance
    C = sensitivity
    PCt = prior @ C.T
    S = C @ PCt + measurement_covariance
    S = 0.5 * (S + S.T)
    cholesky = np.linalg.cholesky(S)
    # K = P C' S^-1 via two triangular solves with the Cholesky factor of S.
    gain = np.linalg.solve(cholesky.T, np.linalg.solve(cholesky, PCt.T)).T
    if held is not None:
        gain[held] = 0.0
    whitened = np.linalg.solve(cholesky, innovation)
    new_theta = theta + gain @ innovation
    I_KC = np.eye(theta.shape[0]) - gain @ C
    new_covariance = I_KC @ prior @ I_KC.T + gain @ measurement_covariance @ gain.T
    new_covariance = 0.5 * (new_covariance + new_covariance.T)
    return FilterUpdate(new_theta, new_covariance, gain, S, float(whitened @ whitened))


def apply_floor(theta: np.ndarray, mask: np.ndarray, floor: float | np.ndarray) -> np.ndarray:
    """A copy of ``theta`` with the entries selected by ``mask`` kept at or above ``floor``
    (physical parameters and weights must stay positive); ``floor`` is one number or one per
    selected entry."""
    out = theta.copy()
    out[mask] = np.maximum(out[mask], floor)
    return out
