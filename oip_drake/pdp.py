"""Pontryagin Differentiable Programming: the derivative of an OCP solution with respect to theta.

The derivatives X_k = dx_k/dtheta and U_k = du_k/dtheta of a solved OCP solve an auxiliary LQR
built from the Hamiltonian's second derivatives along the solution (Jin et al. 2020; the paper's
Lemma 2, with the typeset transposes read as inverses, DESIGN section 3):

    A = F - G Huu^-1 Hux,  B = G Huu^-1 G',  M = E - G Huu^-1 Hutheta,
    C = Hxx - Hxu Huu^-1 Hux,  N = Hxtheta - Hxu Huu^-1 Hutheta,
    V_N = h_xx, W_N = h_xtheta,
    V_k = C_k + A_k' (I + V_{k+1} B_k)^-1 V_{k+1} A_k,
    W_k = A_k' (I + V_{k+1} B_k)^-1 (W_{k+1} + V_{k+1} M_k) + N_k,

and a forward pass from X_0 = 0 (the start state is data). The forward pass can stop at the one
index the filter needs. The backward pass also yields the sensitivity as a feedback law,
U_k = K_k X_k + k_k, whose gains serve as the warm start of the next solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from oip_drake.derivatives import ModelDerivatives
from oip_drake.ocp import OCPSolution


@dataclass
class Sensitivity:
    """dx/dtheta and du/dtheta of an OCP solution, up to the requested index."""

    state: np.ndarray  # (K + 1, n, s): X_0 .. X_K
    control: np.ndarray  # (K, m, s): U_0 .. U_{K-1}
    #: The auxiliary LQR's solution as a feedback law U_k = gains[k] X_k + feedforward[k].
    gains: np.ndarray  # (N, m, n)
    feedforward: np.ndarray  # (N, m, s)


class PDPError(RuntimeError):
    """The auxiliary LQR is ill-posed (H_uu singular or a solve failed)."""


def solution_sensitivity(
    derivatives: ModelDerivatives,
    solution: OCPSolution,
    theta: np.ndarray,
    stop_index: int | None = None,
) -> Sensitivity:
    """Differentiates ``solution`` (solved with ``theta``) with respect to theta.

    ``stop_index`` (0 .. N) ends the forward pass at X_{stop_index}; None runs it to N.
    """
    horizon = solution.horizon
    if stop_index is None:
        stop_index = horizon
    if not 0 <= stop_index <= horizon:
        raise ValueError(f"stop_index: expected an integer in [0, {horizon}], got {stop_index}")
    states, controls, costates = solution.states, solution.controls, solution.costates
    first_order = solution.first_order
    if first_order is None:
        first_order = derivatives.first_order(states[:-1], controls, theta)
    F, G = first_order.F, first_order.G
    H_xx, H_xu, H_uu = derivatives.hessians(states[:-1], controls, costates[1:], theta)
    E, H_xtheta, H_utheta = derivatives.parameter_terms(states[:-1], controls, costates[1:], theta)
    _, _, h_xx, h_xtheta = derivatives.final(states[-1], theta)

    try:
        H_uu_inv = np.linalg.inv(H_uu)
    except np.linalg.LinAlgError as error:
        raise PDPError("H_uu is singular along the solution") from error
    H_ux = np.transpose(H_xu, (0, 2, 1))
    G_Huu_inv = G @ H_uu_inv
    Hxu_Huu_inv = H_xu @ H_uu_inv
    A = F - G_Huu_inv @ H_ux
    B = G_Huu_inv @ np.transpose(G, (0, 2, 1))
    M = E - G_Huu_inv @ H_utheta
    C = H_xx - Hxu_Huu_inv @ H_ux
    N = H_xtheta - Hxu_Huu_inv @ H_utheta

    n, s = E.shape[1], E.shape[2]
    identity = np.eye(n)
    # T_k = (I + V_{k+1} B_k)^-1 [V_{k+1} A_k | V_{k+1} M_k + W_{k+1}]
    solved_state = np.empty((horizon, n, n))
    solved_parameter = np.empty((horizon, n, s))
    V, W = h_xx, h_xtheta
    for k in range(horizon - 1, -1, -1):
        right_hand_side = np.concatenate([V @ A[k], V @ M[k] + W], axis=1)
        try:
            solved = np.linalg.solve(identity + V @ B[k], right_hand_side)
        except np.linalg.LinAlgError as error:
            raise PDPError(f"I + V B is singular at stage {k}") from error
        solved_state[k] = solved[:, :n]
        solved_parameter[k] = solved[:, n:]
        V = C[k] + A[k].T @ solved_state[k]
        V = 0.5 * (V + V.T)
        W = A[k].T @ solved_parameter[k] + N[k]

    G_T = np.transpose(G, (0, 2, 1))
    gains = -H_uu_inv @ (H_ux + G_T @ solved_state)
    feedforward = -H_uu_inv @ (H_utheta + G_T @ solved_parameter)

    X = np.zeros((stop_index + 1, n, s))
    U = np.empty((stop_index, gains.shape[1], s))
    for k in range(stop_index):
        U[k] = gains[k] @ X[k] + feedforward[k]
        X[k + 1] = F[k] @ X[k] + G[k] @ U[k] + E[k]
    return Sensitivity(state=X, control=U, gains=gains, feedforward=feedforward)
