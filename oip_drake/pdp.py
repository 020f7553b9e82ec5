"""Pontryagin Differentiable Programming: the derivative of an OCP solution.

The derivatives X_k = dx_k/dtheta and U_k = du_k/dtheta of a solved OCP solve an auxiliary LQ
problem built from the Hamiltonian's second derivatives along the solution (Jin et al. 2020):

    minimise  sum_k 1/2 [X; U]' [[H_xx, H_xu], [H_ux, H_uu]] [X; U] + [X; U]' [H_xtheta; H_utheta]
              + 1/2 X_N' h_xx X_N + X_N' h_xtheta
    subject to X_{k+1} = F_k X_k + G_k U_k + E_k,  X_0 = 0,

with F, G, E the derivatives of the discrete dynamics with respect to x, u and theta. Its
quadratic part is exactly the Newton step's at the solution, so both are solved by the one
Riccati recursion of :mod:`oip_drake.riccati`: the parameters are s extra right-hand-side
columns (linear terms H_xtheta, H_utheta and forcing E) of the pass that also yields the
solution's feedback gains K_k. The Newton solver runs that pass once at its solution
(:func:`solution_pass`); :func:`solution_sensitivity` then only rolls the policy out.

The same pass also gives the derivative with respect to the initial state, Phi_k = dx_k/dx_0:
the closed-loop transition Phi_{k+1} = (F_k + G_k K_k) Phi_k, Phi_0 = I (a forward pass with
initial condition I and no forcing).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from oip_drake.derivatives import ModelDerivatives, StageFirstOrder
from oip_drake.riccati import backward_pass, forward_pass, stage_problem

if TYPE_CHECKING:
    from oip_drake.ocp import OCPSolution


class PDPError(RuntimeError):
    """The auxiliary LQ problem is ill-posed (some Q_uu is not positive definite)."""


@dataclass
class SolutionPass:
    """The Riccati pass at a solution: feedback gains and, optionally, the parameter columns.

    Kept with the solution so that PDP (:func:`solution_sensitivity`) and the next warm start
    (:func:`predicted_solution`) need no second backward pass.

    Args:
        theta: the theta the solution was solved with.
        dynamics: (N, n, m + n) the linearised dynamics [G_k F_k].
        gains: (N, m, n) the feedback gains K_k.
        parameter_feedforward: (N, m, s) the feedforward of each parameter column; None without
            the columns.
        parameter_forcing: (N, n, s) E_k = dF/dtheta; None without the columns.
        value_hessian: (N + 1, n, n) the value function's Hessian S_k = d lambda_k / d x_k, or None.
        parameter_value_gradient: (N + 1, n, s) W_k = d lambda_k / d theta (with the parameter
            columns), or None.
    """

    theta: np.ndarray
    dynamics: np.ndarray
    gains: np.ndarray
    parameter_feedforward: np.ndarray | None = None
    parameter_forcing: np.ndarray | None = None
    value_hessian: np.ndarray | None = None
    parameter_value_gradient: np.ndarray | None = None


@dataclass
class Sensitivity:
    """dx/dtheta and du/dtheta of an OCP solution up to the requested index K (and dx/dx_0): what
    the filter's measurement Jacobian is made of.

    Args:
        state: (K + 1, n, s) X_0 .. X_K, X_k = dx_k/dtheta.
        control: (K, m, s) U_0 .. U_{K-1}, U_k = du_k/dtheta.
        gains: (N, m, n) the auxiliary LQ problem's feedback law U_k = gains[k] X_k + feedforward[k] ...
        feedforward: (N, m, s) ... and its feedforward.
        initial_state: (K + 1, n, n) Phi_k = dx_k/dx_0, when requested, else None.
        initial_state_control: (K, m, n) du_k/dx_0, when requested, else None.
    """

    state: np.ndarray
    control: np.ndarray
    gains: np.ndarray
    feedforward: np.ndarray
    initial_state: np.ndarray | None = None
    initial_state_control: np.ndarray | None = None


def parameter_columns(
    derivatives: ModelDerivatives,
    states: np.ndarray,
    controls: np.ndarray,
    costates: np.ndarray,
    theta,
    final_parameter_gradient: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """PDP's right-hand sides along a trajectory: (H_xtheta, H_utheta, E, h_xtheta).

    Args:
        derivatives: the model's compiled derivatives.
        states: (N + 1, n) the trajectory's states.
        controls: (N, m) its inputs.
        costates: (N + 1, n) its costates (the Hamiltonian's multipliers).
        theta: the parameters.
        final_parameter_gradient: h_xtheta at ``states[-1]`` when the caller has it (from
            ``derivatives.final``), else evaluated here.
    """
    E, H_xtheta, H_utheta = derivatives.parameter_terms(states[:-1], controls, costates[1:], theta)
    h_xtheta = final_parameter_gradient
    if h_xtheta is None:
        _, _, _, h_xtheta = derivatives.final(states[-1], theta)
    return H_xtheta, H_utheta, E, h_xtheta


def solution_pass(
    derivatives: ModelDerivatives,
    states: np.ndarray,
    controls: np.ndarray,
    costates: np.ndarray,
    theta: np.ndarray,
    first_order: StageFirstOrder | None = None,
    hessians: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> SolutionPass:
    """The Riccati pass at a solution (``states``, ``controls``, ``costates`` under ``theta``)
    with the parameter columns, from the model's compiled ``derivatives``.

    ``first_order`` and ``hessians`` (H_xx, H_xu, H_uu) at the solution, when already evaluated.
    Raises :class:`PDPError` when some Q_uu is not positive definite (not a strict minimum).
    """
    if first_order is None:
        first_order = derivatives.first_order(states[:-1], controls, theta)
    n = states.shape[1]
    if hessians is None:
        hessians = derivatives.hessians(states[:-1], controls, costates[1:], theta)
    _, _, h_xx, h_xtheta = derivatives.final(states[-1], theta)
    H_xtheta, H_utheta, E, _ = parameter_columns(derivatives, states, controls, costates, theta, h_xtheta)
    problem = stage_problem(first_order.F, first_order.G, hessians, H_xtheta, H_utheta, E, h_xx, h_xtheta)
    policy = backward_pass(problem)
    if policy is None:
        raise PDPError("Q_uu is not positive definite along the solution")
    return SolutionPass(
        theta=np.array(theta, dtype=float),
        dynamics=problem.dynamics,
        gains=policy.gains,
        parameter_feedforward=policy.feedforward,
        parameter_forcing=E,
        value_hessian=policy.values[:, :, :n],
        parameter_value_gradient=policy.values[:, :, n:],
    )


def solution_sensitivity(
    derivatives: ModelDerivatives,
    solution: OCPSolution,
    theta: np.ndarray,
    stop_index: int | None = None,
    initial_state: bool = False,
) -> Sensitivity:
    """Differentiates ``solution`` (solved with ``theta``) with respect to theta (and x_0), with
    the model's compiled ``derivatives``.

    Uses the Riccati pass the solver left at the solution when it has the parameter columns
    for this theta, else runs that pass here. ``stop_index`` (0 .. N) ends the forward pass at
    X_{stop_index}; None runs it to N. ``initial_state`` adds Phi_k = dx_k/dx_0.
    """
    horizon = solution.horizon
    if stop_index is None:
        stop_index = horizon
    if not (isinstance(stop_index, (int, np.integer)) and 0 <= stop_index <= horizon):
        raise ValueError(f"stop_index: expected an integer in [0, {horizon}], got {stop_index}")
    riccati = solution.solution_pass
    if riccati is None or riccati.parameter_feedforward is None or not np.array_equal(riccati.theta, theta):
        riccati = solution_pass(
            derivatives, solution.states, solution.controls, solution.costates, theta, solution.first_order
        )
    feedforward, forcing = riccati.parameter_feedforward, riccati.parameter_forcing
    n, s = forcing.shape[1], forcing.shape[2]
    initial = np.zeros((n, s))
    if initial_state:
        m = feedforward.shape[1]
        feedforward = np.concatenate([feedforward, np.zeros((horizon, m, n))], axis=2)
        forcing = np.concatenate([forcing, np.zeros((horizon, n, n))], axis=2)
        initial = np.concatenate([initial, np.eye(n)], axis=1)
    X, U = forward_pass(riccati.dynamics, riccati.gains, feedforward, forcing, initial, stop_index)
    sensitivity = Sensitivity(
        state=X[:, :, :s],
        control=U[:, :, :s],
        gains=riccati.gains,
        feedforward=riccati.parameter_feedforward,
    )
    if initial_state:
        sensitivity.initial_state = X[:, :, s:]
        sensitivity.initial_state_control = U[:, :, s:]
    return sensitivity


def predicted_solution(
    riccati: SolutionPass,
    states: np.ndarray,
    controls: np.ndarray,
    costates: np.ndarray,
    offset: int,
    theta: np.ndarray,
    start_state: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The solution of the OCP's tail from stage ``offset``, to first order in the changes.

    ``states``, ``controls``, ``costates`` are the solution the pass ``riccati`` was computed
    at. The tail's problem starts at ``start_state`` instead of ``states[offset]`` and has
    ``theta`` instead of ``riccati.theta``; by the principle of optimality the tail of the
    solution solves it for no change, and one closed-loop rollout of the deviations
    (dx_{k+1} = F dx + G du + E dtheta, du = K dx + k_theta dtheta) gives the first-order
    correction; the costates move by S_k dx_k + W_k dtheta. Returns the tail's (states,
    controls, costates): with the costates predicted too, the Newton step from this guess
    converges quadratically (stale costates made its first step only linear).
    """
    change = theta - riccati.theta
    feedforward = np.einsum("kis,s->ki", riccati.parameter_feedforward[offset:], change)[:, :, None]
    forcing = np.einsum("kis,s->ki", riccati.parameter_forcing[offset:], change)[:, :, None]
    deviation = (start_state - states[offset])[:, None]
    dX, dU = forward_pass(riccati.dynamics[offset:], riccati.gains[offset:], feedforward, forcing, deviation)
    dx = dX[:, :, 0]
    dlambda = np.einsum("kij,kj->ki", riccati.value_hessian[offset:], dx) + np.einsum(
        "kis,s->ki", riccati.parameter_value_gradient[offset:], change
    )
    return states[offset:] + dx, controls[offset:] + dU[:, :, 0], costates[offset:] + dlambda
