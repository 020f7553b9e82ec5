"""The one Riccati recursion of the package: LQ subproblems in Q-function form.

Both the Newton step of the OCP solver and PDP's derivative of the solution are solutions of a
time-varying LQ problem along a trajectory of N stages,

    minimise  sum_k 1/2 z_k' H_k z_k + z_k' q_k  +  1/2 x_N' H_N x_N + x_N' q_N,   z_k = (u_k, x_k),
    subject to x_{k+1} = [G_k F_k] z_k + f_k,

whose linear terms q_k and affine dynamics terms f_k come in columns: the Newton step has one
column (the cost gradient and the dynamics gaps), PDP one per parameter (H_utheta, H_xtheta and
E = dF/dtheta). The quadratic data (H_k, G_k, F_k) are shared, so one backward pass solves every
column at once: each stage forms the action-value function Q_k = H_k + [G F]' [S_{k+1} | L_{k+1}]
(with the value function's Hessian S and one linear term per column in L), solves Q_uu once for
the policy (the feedback gain K_k and one feedforward term per column), and passes the value
function S_k, L_k to the stage before. :func:`forward_pass` then rolls the policy out for any
initial condition: X_0 = 0 for the parameter columns, X_0 = I for the derivative with respect to
the initial state (the closed-loop transition of the solution).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

try:  # numpy's solve gufunc without the Python wrapper: 3x faster on the 4x4 systems of a stage.
    from numpy.linalg import _umath_linalg

    _solve = _umath_linalg.solve
except (ImportError, AttributeError):  # pragma: no cover - other numpy builds
    _solve = np.linalg.solve


@dataclass
class LQProblem:
    """The LQ data along N stages, in the variable order z_k = (u_k, x_k).

    Args:
        dynamics: [G_k F_k] of each stage (N, n, m + n).
        hessian: [[H_uu H_ux], [H_xu H_xx]] of each stage (N, m + n, m + n).
        linear: the columns of [q_u; q_x] of each stage (N, m + n, c).
        forcing: the columns of f_k, the affine term of the dynamics (N, n, c).
        final_hessian: H_N (n, n).
        final_linear: the columns of q_N (n, c).
    """

    dynamics: np.ndarray  # (N, n, m + n): [G_k F_k]
    hessian: np.ndarray  # (N, m + n, m + n): [[H_uu H_ux], [H_xu H_xx]]
    linear: np.ndarray  # (N, m + n, c): columns of [q_u; q_x]
    forcing: np.ndarray  # (N, n, c): columns of f_k
    final_hessian: np.ndarray  # (n, n)
    final_linear: np.ndarray  # (n, c)

    @property
    def sizes(self) -> tuple[int, int, int, int]:
        """(N, n, m, c)."""
        horizon, n, nm = self.dynamics.shape
        return horizon, n, nm - n, self.linear.shape[2]


@dataclass
class LQPolicy:
    """The solution of an :class:`LQProblem`: u_k = K_k x_k + feedforward_k (one column each).

    Args:
        gains: K_k (N, m, n).
        feedforward: one feedforward term per column (N, m, c).
        control_hessian: Q_uu of each stage, regularised as solved (N, m, m).
        control_gradient: Q_u of each stage and column (N, m, c).
        values: the value function [S_k | L_k] of each stage k = 0 .. N (N + 1, n, n + c).
    """

    gains: np.ndarray  # (N, m, n)
    feedforward: np.ndarray  # (N, m, c)
    #: Q_uu of each stage (regularised as solved) and Q_u of each column, for expected decreases.
    control_hessian: np.ndarray  # (N, m, m)
    control_gradient: np.ndarray  # (N, m, c)
    #: The value function of each stage k = 0 .. N: [S_k | L_k], its Hessian and one linear
    #: term per column. At a solution, the Newton column's L_k is the costate lambda_k.
    values: np.ndarray  # (N + 1, n, n + c)


def stage_problem(
    F: np.ndarray,
    G: np.ndarray,
    hessians: tuple[np.ndarray, np.ndarray, np.ndarray],
    linear_x: np.ndarray,
    linear_u: np.ndarray,
    forcing: np.ndarray,
    final_hessian: np.ndarray,
    final_linear: np.ndarray,
) -> LQProblem:
    """Assembles an :class:`LQProblem` from per-stage blocks (columns in the last axis).

    ``F`` (N, n, n) and ``G`` (N, n, m) are the dynamics Jacobians, ``hessians`` is (H_xx, H_xu,
    H_uu); ``linear_x`` (N, n, c), ``linear_u`` (N, m, c), ``forcing`` (N, n, c); ``final_hessian``
    (n, n) and ``final_linear`` (n, c).
    """
    H_xx, H_xu, H_uu = hessians
    horizon, n, m = G.shape
    dynamics = np.concatenate([G, F], axis=2)
    hessian = np.empty((horizon, m + n, m + n))
    hessian[:, :m, :m] = H_uu
    hessian[:, :m, m:] = np.transpose(H_xu, (0, 2, 1))
    hessian[:, m:, :m] = H_xu
    hessian[:, m:, m:] = H_xx
    linear = np.concatenate([linear_u, linear_x], axis=1)
    return LQProblem(dynamics, hessian, linear, forcing, final_hessian, final_linear)


def backward_pass(problem: LQProblem, regularisation: float = 0.0) -> LQPolicy | None:
    """Solves ``problem`` backwards in time; None when some Q_uu is not positive definite.

    ``regularisation`` is added to the diagonal of every stage's and the final Hessian (a
    proximal term on both states and inputs, as an interior-point method's inertia correction
    does); large enough, it makes every Q_uu positive definite.
    Finiteness and definiteness are checked once, after the pass, not stage by stage.
    """
    horizon, n, m, c = problem.sizes
    # Per stage, the product [S | L] B_k with B_k = [[G F f], [0 0 I]] gives [S G, S F, S f + L]
    # in one multiplication; [G F]' times that plus [H | q] is [Q_zz | Q_z] for every column.
    augmented_dynamics = np.zeros((horizon, n + c, m + n + c))
    augmented_dynamics[:, :n, : m + n] = problem.dynamics
    augmented_dynamics[:, :n, m + n :] = problem.forcing
    augmented_dynamics[:, n:, m + n :] = np.eye(c)
    hessian, final_hessian = problem.hessian, problem.final_hessian
    if regularisation:
        hessian = hessian + regularisation * np.eye(m + n)
        final_hessian = final_hessian + regularisation * np.eye(n)
    stage_terms = np.concatenate([hessian, problem.linear], axis=2)
    dynamics_transposed = np.ascontiguousarray(np.transpose(problem.dynamics, (0, 2, 1)))
    # Every product of the loop writes into preallocated arrays (out=): on a stage's small
    # matrices numpy's call overhead, not the arithmetic, is most of the time.
    action_values = np.empty((horizon, m + n, m + n + c))  # [Q_zz | Q_z] of each stage
    solutions = np.empty((horizon, m, n + c))
    values = np.empty((horizon + 1, n, n + c))
    values[horizon, :, :n] = final_hessian
    values[horizon, :, n:] = problem.final_linear
    propagated = np.empty((n, m + n + c))
    reduction = np.empty((n, n + c))
    dot, add, subtract, solve = np.dot, np.add, np.subtract, _solve
    # The per-stage views come from iterating the arrays (in C), not from indexing in the loop:
    # stage k = N - 1 .. 0, with V_{k+1} from values[N .. 1] and V_k written into values[N - 1 .. 0].
    backwards = slice(None, None, -1)
    stages = zip(
        values[:0:-1],
        augmented_dynamics[backwards],
        dynamics_transposed[backwards],
        stage_terms[backwards],
        action_values[backwards],
        action_values[backwards, :m, :m],
        action_values[backwards, :m, m:],
        action_values[backwards, m:, :m],
        action_values[backwards, m:, m:],
        solutions[backwards],
        values[-2::-1],
        strict=True,
    )
    with np.errstate(all="ignore"):
        # V = [S | L] (the value function), B the augmented dynamics, D' = [G F]'.
        for V_next, B, D_t, terms, Q, Q_uu, Q_u_rest, Q_xu, Q_x_rest, solution, V in stages:
            dot(V_next, B, out=propagated)
            dot(D_t, propagated, out=Q)
            add(terms, Q, out=Q)
            solve(Q_uu, Q_u_rest, out=solution)
            dot(Q_xu, solution, out=reduction)
            subtract(Q_x_rest, reduction, out=V)
        if not np.isfinite(solutions).all():
            return None
    control_hessian = np.ascontiguousarray(action_values[:, :m, :m])
    try:
        np.linalg.cholesky(control_hessian)
    except np.linalg.LinAlgError:
        return None
    return LQPolicy(
        gains=-solutions[:, :, :n],
        feedforward=-solutions[:, :, n:],
        control_hessian=control_hessian,
        control_gradient=np.ascontiguousarray(action_values[:, :m, m + n :]),
        values=values,
    )


def forward_pass(
    dynamics: np.ndarray,
    gains: np.ndarray,
    feedforward: np.ndarray,
    forcing: np.ndarray,
    initial: np.ndarray,
    stop_index: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Rolls out u_k = K_k x_k + feedforward_k, x_{k+1} = [G F] (u_k, x_k) + f_k for each column.

    ``dynamics`` (N, n, m + n), ``gains`` (N, m, n), ``feedforward`` (N, m, c), ``forcing``
    (N, n, c), ``initial`` (n, c), all float64. Returns X (K + 1, n, c) and U (K, m, c),
    K = ``stop_index`` in 0 .. N (default N).
    """
    horizon, n, _ = dynamics.shape
    stop = horizon if stop_index is None else stop_index
    if not 0 <= stop <= horizon:
        raise ValueError(f"stop_index: expected 0 .. {horizon}, got {stop_index!r}")
    m, c = feedforward.shape[1], feedforward.shape[2]
    X = np.empty((stop + 1, n, c))
    U = np.empty((stop, m, c))
    X[0] = initial
    input_response = np.empty((n, c))
    dot, add = np.dot, np.add
    dynamics, gains, feedforward, forcing = dynamics[:stop], gains[:stop], feedforward[:stop], forcing[:stop]
    stages = zip(
        X[:-1], X[1:], U, gains, feedforward, dynamics[:, :, m:], dynamics[:, :, :m], forcing, strict=True
    )
    for x, x_next, u, K, k_ff, F, G, f in stages:
        dot(K, x, out=u)
        add(u, k_ff, out=u)
        dot(F, x, out=x_next)
        dot(G, u, out=input_response)
        add(x_next, input_response, out=x_next)
        add(x_next, f, out=x_next)
    return X, U
